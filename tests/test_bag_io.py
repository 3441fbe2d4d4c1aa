"""Round trips, crash recovery and metadata of the bags room: writer, readers, recovery (no
rclpy needed)."""

from __future__ import annotations

import queue
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from bringup_scripts.bags.files import BagError
from bringup_scripts.bags.reader import bag_message_counts, bag_topics, read_messages
from bringup_scripts.bags.recover import recover_bag
from bringup_scripts.bags.writer import BagWriter, qos_profile_yaml

with warnings.catch_warnings():  # mcap_ros2.reader warns that it is deprecated, on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

REPO = Path(__file__).resolve().parents[1]
TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
TOPICS = {
    "/robot_1/odom": "nav_msgs/msg/Odometry",
    "/robot_1/cmd_vel": "geometry_msgs/msg/Twist",
    "/robot_1/slip": "geometry_msgs/msg/Vector3Stamped",
    "/clock": "rosgraph_msgs/msg/Clock",
}


# ------------------------------------------------------------------ message factory
def _time(ns: int) -> Any:
    return TS.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _vec(x: float, y: float, z: float) -> Any:
    return TS.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def make_msg(msgtype: str, i: int, stamp_ns: int) -> Any:
    """A message of ``msgtype`` whose every field depends on ``i``."""
    t = TS.types
    f = i * 0.37 - 1.5
    header = t["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=f"frame_{i % 7}")
    twist = t["geometry_msgs/msg/Twist"](linear=_vec(f, -f, 0.1 * i),
                                         angular=_vec(0.0, 1e-3 * i, -f))
    if msgtype == "geometry_msgs/msg/Twist":
        return twist
    if msgtype == "geometry_msgs/msg/Vector3Stamped":
        return t[msgtype](header=header, vector=_vec(f * 2, f * 3, -i))
    if msgtype == "rosgraph_msgs/msg/Clock":
        return t[msgtype](clock=_time(stamp_ns))
    assert msgtype == "nav_msgs/msg/Odometry"
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=f, y=2 * f, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(f), w=np.cos(f)))
    cov = np.arange(36, dtype=np.float64) * f
    return t[msgtype](
        header=header, child_frame_id=f"base_link_{i}",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov[::-1].copy()))


def plain(obj: Any) -> Any:
    """Nested dicts/lists of primitives from rosbags or mcap_ros2 message objects."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [plain(x) for x in obj]
    if hasattr(obj, "__dataclass_fields__"):
        return {k: plain(getattr(obj, k)) for k in obj.__dataclass_fields__ if k != "__msgtype__"}
    if hasattr(obj, "__slots__") and not isinstance(obj, (int, float, str, bytes)):
        return {k: plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def write_sample_bag(bag_dir: Path, n: int = 200, **kw: Any) -> list[tuple[str, int, Any]]:
    """Write ``n`` messages cycling over TOPICS; returns (topic, log_time, msg) as written."""
    written = []
    with BagWriter(bag_dir, **kw) as w:
        for topic, msgtype in TOPICS.items():
            w.add_topic(topic, msgtype, qos_profiles_yaml=qos_profile_yaml(depth=5))
        w.add_topic("/robot_1/odom", "nav_msgs/msg/Odometry")  # idempotent
        names = list(TOPICS)
        for i in range(n):
            topic = names[i % len(names)]
            log_ns = T0 + i * 1_000_000
            msg = make_msg(TOPICS[topic], i, log_ns - 500)
            w.write(topic, log_ns, TS.serialize_cdr(msg, TOPICS[topic]),
                    publish_time_ns=log_ns - 500)
            written.append((topic, log_ns, msg))
        assert w.message_count == n
    return written


def read_anyreader(bag_dir: Path) -> list[tuple[str, str, int, Any]]:
    with AnyReader([bag_dir]) as r:
        return [(c.topic, c.msgtype, t, plain(r.deserialize(raw, c.msgtype)))
                for c, t, raw in r.messages()]


def read_mcap_ros2(bag_dir: Path) -> list[tuple[str, str, int, Any]]:
    return [(m.channel.topic, m.schema.name, m.log_time_ns, plain(m.ros_msg))
            for m in read_ros2_messages(str(bag_dir / f"{bag_dir.name}_0.mcap"))]


def load_meta(bag_dir: Path) -> dict[str, Any]:
    return yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


# ------------------------------------------------------------------------- tests
def test_round_trip_two_independent_readers(tmp_path: Path) -> None:
    bag = tmp_path / "run1"
    written = write_sample_bag(bag)
    expected = [(tp, TOPICS[tp], t, plain(m)) for tp, t, m in written]
    assert expected[0][3]["pose"]["covariance"][5] != 0.0  # the comparison sees real data
    assert read_anyreader(bag) == expected
    assert read_mcap_ros2(bag) == expected
    ours = [(m.topic, m.msgtype, m.log_time_ns, plain(m.message)) for m in read_messages(bag)]
    assert ours == expected

    meta = load_meta(bag)
    per_topic = {x["topic_metadata"]["name"]: x["message_count"]
                 for x in meta["topics_with_message_count"]}
    assert per_topic == {tp: 50 for tp in TOPICS} == bag_message_counts(bag)
    assert meta["message_count"] == 200 == meta["files"][0]["message_count"]
    assert bag_topics(bag) == TOPICS
    with AnyReader([bag]) as r:
        assert r.message_count == 200
        assert {c.topic: c.msgcount for c in r.connections} == per_topic


def test_metadata_yaml_is_rosbag2_v9(tmp_path: Path) -> None:
    bag = tmp_path / "meta_bag"
    write_sample_bag(bag, n=40)
    meta = load_meta(bag)
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["meta_bag_0.mcap"]
    assert meta["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert meta["duration"] == {"nanoseconds": 39 * 1_000_000}
    assert meta["compression_format"] == "" and meta["compression_mode"] == ""
    assert meta["ros_distro"] == "jazzy"
    assert meta["custom_data"] == {"slipswarm_bag_state": "closed"}
    assert meta["files"] == [{"path": "meta_bag_0.mcap",
                              "starting_time": {"nanoseconds_since_epoch": T0},
                              "duration": {"nanoseconds": 39 * 1_000_000},
                              "message_count": 40}]
    odom = next(x["topic_metadata"] for x in meta["topics_with_message_count"]
                if x["topic_metadata"]["name"] == "/robot_1/odom")
    assert odom["type"] == "nav_msgs/msg/Odometry"
    assert odom["serialization_format"] == "cdr"
    assert odom["type_description_hash"] == TS.hash_rihs01("nav_msgs/msg/Odometry")
    qos = odom["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["history"] == "keep_last" and qos[0]["depth"] == 5
    assert qos[0]["reliability"] == "reliable" and qos[0]["durability"] == "volatile"

    from mcap.reader import make_reader
    with open(bag / "meta_bag_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        embedded = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert header.profile == "ros2" and "slipswarm" in header.library
    ch = channels["/robot_1/odom"]
    assert ch.message_encoding == "cdr"
    assert ch.metadata["topic_type_hash"] == odom["type_description_hash"]
    assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == qos
    schema = summary.schemas[ch.schema_id]
    assert schema.encoding == "ros2msg" and schema.name == "nav_msgs/msg/Odometry"
    assert b"\n" + b"=" * 80 + b"\nMSG: geometry_msgs/Quaternion\n" in schema.data
    assert summary.chunk_indexes and summary.chunk_indexes[0].compression in {"zstd", "lz4"}
    assert yaml.safe_load(embedded[0].metadata["serialized_metadata"])["message_count"] == 40


def test_refuses_non_empty_dir_and_conflicting_type(tmp_path: Path) -> None:
    bag = tmp_path / "busy"
    bag.mkdir()
    (bag / "notes.txt").write_text("keep me")
    with pytest.raises(BagError, match="non-empty"):
        BagWriter(bag)
    assert (bag / "notes.txt").read_text() == "keep me" and len(list(bag.iterdir())) == 1

    with BagWriter(tmp_path / "ok") as w:
        w.add_topic("/a", "geometry_msgs/msg/Twist")
        w.add_topic("/a", "geometry_msgs/msg/Twist")
        with pytest.raises(BagError, match="already recorded"):
            w.add_topic("/a", "nav_msgs/msg/Odometry")
        with pytest.raises(BagError, match="unregistered"):
            w.write("/b", T0, b"\x00\x01\x00\x00")
    w.close()  # idempotent
    with pytest.raises(BagError, match="closed"):
        w.write("/a", T0, b"")
    assert bag_topics(tmp_path / "ok") == {"/a": "geometry_msgs/msg/Twist"}


def test_read_messages_filters_topics_in_log_time_order(tmp_path: Path) -> None:
    bag = tmp_path / "filt"
    with BagWriter(bag, chunk_size=2048) as w:  # many small chunks, written out of order
        w.add_topic("/cmd", "geometry_msgs/msg/Twist")
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for i in range(300):
            t = T0 + ((i * 7919) % 300) * 1000
            w.write("/cmd", t, TS.serialize_cdr(make_msg("geometry_msgs/msg/Twist", i, t),
                                                "geometry_msgs/msg/Twist"))
            w.write("/clock", t + 1, TS.serialize_cdr(make_msg("rosgraph_msgs/msg/Clock", i, t),
                                                      "rosgraph_msgs/msg/Clock"))
    only = list(read_messages(bag, topics=["/clock"]))
    assert len(only) == 300 and {m.topic for m in only} == {"/clock"}
    times = [m.log_time_ns for m in only]
    assert times == sorted(times) and times[0] == T0 + 1
    assert all(m.message.clock.nanosec == (m.log_time_ns - 1) % 10**9 for m in only)
    assert len(list(read_messages(bag))) == 600
    assert list(read_messages(bag, topics=[])) == []

    swapped = tmp_path / "swapped"  # one chunk, messages out of order inside it
    with BagWriter(swapped) as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for i in range(100):
            t = T0 + (i ^ 1) * 1000
            w.write("/clock", t, TS.serialize_cdr(make_msg("rosgraph_msgs/msg/Clock", i, t),
                                                  "rosgraph_msgs/msg/Clock"))
    assert [m.log_time_ns for m in read_messages(swapped)] == [T0 + i * 1000 for i in range(100)]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunks_read_as_mcap_reads_them(tmp_path: Path, compression: str,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """read_raw parses chunks itself (struct over the records, 15x mcap's reader): every
    message, its topic, log time and bytes are what mcap's own reader gives; a corrupt chunk is
    one BagError, not a traceback from the decompressor or silently fewer messages."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    import bringup_scripts.bags.writer as bag_module
    from bringup_scripts.bags.reader import read_raw

    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    monkeypatch.setattr(bag_module, "_pick_compression", lambda: kind)
    bag = tmp_path / compression
    write_sample_bag(bag, n=600, chunk_size=4096)
    path = bag / f"{bag.name}_0.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert {c.compression for c in reader.get_summary().chunk_indexes} == \
            {"" if compression == "none" else compression}
        want = [(c.topic, m.log_time, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=True)]
    got = [(m.topic, m.log_time_ns, m.data) for m in read_raw(bag)]
    assert len(got) == 600 and got == want

    with open(path, "rb") as f:
        first = min(make_reader(f).get_summary().chunk_indexes,
                    key=lambda c: c.chunk_start_offset)
    data = bytearray(path.read_bytes())
    # the chunk's records: for "none" the first record's length, else compressed bytes
    at = first.chunk_start_offset + 9 + 32 + len("" if compression == "none" else compression) + 8
    data[at + 1:at + 9] = b"\xff" * 8
    path.write_bytes(bytes(data))
    with pytest.raises(BagError, match="chunk at byte"):
        list(read_raw(bag))


def test_recover_truncated_tail_keeps_every_flushed_chunk(tmp_path: Path) -> None:
    src = tmp_path / "src"
    w = BagWriter(src, chunk_size=10**9, flush_period_s=1e9)  # chunks only on explicit flush
    w.add_topic("/cmd", "geometry_msgs/msg/Twist")
    mcap = src / "src_0.mcap"
    sizes = []
    for i in range(500):
        w.write("/cmd", T0 + i, TS.serialize_cdr(make_msg("geometry_msgs/msg/Twist", i, T0),
                                                 "geometry_msgs/msg/Twist"))
        if i % 100 == 99:
            w.flush()
            sizes.append(mcap.stat().st_size)
    provisional = (src / "metadata.yaml").read_text()
    assert "provisional" in provisional
    w.close()
    data = mcap.read_bytes()
    index_len = 1 + 8 + 2 + 4 + 100 * 16  # the MessageIndex record that follows each chunk
    for k, size in enumerate(sizes[:-1]):
        chunk_end = sizes[k + 1] - index_len
        assert (size + chunk_end) // 2 > size + 30
        # cuts inside chunk k+1 lose it; a cut inside its message index only loses the index
        for cut, expect in ((size + 1, 100 * (k + 1)), (size + 30, 100 * (k + 1)),
                            ((size + chunk_end) // 2, 100 * (k + 1)),
                            (chunk_end - 1, 100 * (k + 1)), (sizes[k + 1] - 1, 100 * (k + 2))):
            bag = tmp_path / f"cut_{k}_{cut}"
            bag.mkdir()
            (bag / "metadata.yaml").write_text(provisional)
            (bag / "src_0.mcap").write_bytes(data[:cut])
            assert recover_bag(bag) == expect
            assert len(read_anyreader(bag)) == expect
            assert [m.log_time_ns for m in read_messages(bag)] == [T0 + j for j in range(expect)]
            assert load_meta(bag)["custom_data"] == {"slipswarm_bag_state": "recovered"}
            assert not list(bag.glob("*.tmp"))
    assert recover_bag(src) == 500  # a cleanly closed bag is left as it is
    assert mcap.read_bytes() == data


CRASH_WRITER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[2])
    from rosbags.typesys import Stores, get_typestore
    from bringup_scripts.bags.writer import BagWriter, qos_profile_yaml
    ts = get_typestore(Stores.ROS2_JAZZY)
    Twist, Vector3 = ts.types["geometry_msgs/msg/Twist"], ts.types["geometry_msgs/msg/Vector3"]
    w = BagWriter(sys.argv[1], chunk_size=16 * 1024, flush_period_s=0.2)
    w.add_topic("/cmd_vel", "geometry_msgs/msg/Twist", qos_profiles_yaml=qos_profile_yaml())
    w.add_topic("/silent", "rosgraph_msgs/msg/Clock")  # registered, never written
    reported, i = 0, 0
    while True:
        msg = Twist(linear=Vector3(x=float(i), y=0.5, z=0.0), angular=Vector3(x=0.0, y=0.0, z=-i))
        w.write("/cmd_vel", time.time_ns(), ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))
        i += 1
        if w.flushed_message_count != reported:
            reported = w.flushed_message_count
            print(reported, flush=True)
        if i % 50 == 0:
            time.sleep(0.002)
""")


def test_sigkill_then_recover(tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", CRASH_WRITER, str(bag), str(REPO)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    reports: list[int] = []
    deadline = time.monotonic() + 30.0
    try:
        while len(reports) < 6 and time.monotonic() < deadline:
            try:
                reports.append(int(lines.get(timeout=0.1)))
            except queue.Empty:
                assert proc.poll() is None, proc.stderr.read()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert len(reports) >= 6, f"writer reported only {reports} before the deadline"
    while True:  # lines printed before the kill count as acknowledged
        try:
            reports.append(int(lines.get(timeout=0.2)))
        except queue.Empty:
            break
    last = reports[-1]
    assert last > 0 and reports == sorted(reports)
    meta_before = load_meta(bag)
    assert meta_before["custom_data"] == {"slipswarm_bag_state": "provisional"}

    recovered = recover_bag(bag)
    assert recovered >= last
    msgs = read_anyreader(bag)
    assert len(msgs) == recovered == len(read_mcap_ros2(bag)) == load_meta(bag)["message_count"]
    xs = [m[3]["linear"]["x"] for m in msgs]
    assert xs == [float(j) for j in range(recovered)]  # nothing lost or reordered before the cut
    assert bag_message_counts(bag) == {"/cmd_vel": recovered, "/silent": 0}
    assert bag_topics(bag) == {"/cmd_vel": "geometry_msgs/msg/Twist",
                               "/silent": "rosgraph_msgs/msg/Clock"}
    qos = next(t["topic_metadata"]["offered_qos_profiles"]
               for t in load_meta(bag)["topics_with_message_count"]
               if t["topic_metadata"]["name"] == "/cmd_vel")
    assert qos == yaml.safe_load(qos_profile_yaml())


def test_unclosed_bag_reading_says_recover(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "open")
    w.add_topic("/a", "geometry_msgs/msg/Twist")
    w.write("/a", T0, TS.serialize_cdr(make_msg("geometry_msgs/msg/Twist", 1, T0),
                                       "geometry_msgs/msg/Twist"))
    w.flush()
    w.add_topic("/late", "nav_msgs/msg/Odometry")  # its channel record is not on disk yet
    w.flush()
    copy = tmp_path / "copy"  # what a SIGKILL right now would leave behind
    shutil.copytree(tmp_path / "open", copy)
    with pytest.raises(BagError, match="swarm recover "):
        bag_topics(copy)
    assert recover_bag(copy) == 1
    assert bag_topics(copy) == {"/a": "geometry_msgs/msg/Twist", "/late": "nav_msgs/msg/Odometry"}
    assert bag_message_counts(copy) == {"/a": 1, "/late": 0}
    with AnyReader([copy]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == {"/a": 1, "/late": 0}
    assert load_meta(copy)["relative_file_paths"] == ["open_0.mcap"]
    w.close()
    assert bag_message_counts(tmp_path / "open") == {"/a": 1, "/late": 0}
