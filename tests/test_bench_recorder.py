"""``swarm bench recorder``: the smoke mode records every message (and says so), an undersized reader
history loses messages (and the bench says that too), and the fast MCAP path writes what mcap's
own writer writes, byte for byte."""
from __future__ import annotations

import random
import re
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.highlevel import AnyReader

from bringup_scripts.bags.mcap_file import McapFile
from bringup_scripts.bags.reader import bag_message_counts, read_messages
from bringup_scripts.bench import recorder as bench_recorder
from swarm_ros import dds

SMOKE_MESSAGES = int(bench_recorder.SMOKE["rate"] * bench_recorder.SMOKE["seconds"])
SMOKE_PUBLISHERS = int(bench_recorder.SMOKE["publishers"])


def bench(*args: str, domain: int, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bringup_scripts.bench.recorder", *args,
                           "--domain-id", str(domain)], env=dds.environment(domain), cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def figure(pattern: str, text: str) -> float:
    match = re.search(pattern, text, re.MULTILINE)
    assert match, f"no {pattern!r} in:\n{text}"
    return float(match.group(1))


@pytest.mark.graph
@pytest.mark.parametrize("mode", [[], ["--reader-thread"]], ids=["executor", "reader_thread"])
def test_smoke_records_every_message_once(tmp_path: Path, domain_id: int, mode: list[str]) -> None:
    bag = tmp_path / "bag"
    out = bench("--smoke", "--keep", str(bag), *mode, domain=domain_id)
    print(out.stdout, out.stderr)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    offered = figure(r"^offered:\s+(\d+) msgs", text)
    assert offered == SMOKE_MESSAGES
    offered_rate = figure(r"^offered:.* = (\d+) msgs/s", text)
    # figures, not targets (swarm bench recorder judges those): a loaded machine slows the
    # publishers and delays the recorder by any amount, but the pacing never runs ahead
    assert 0 < offered_rate < 1.1 * bench_recorder.SMOKE["rate"]
    assert figure(r"^recorded:\s+(\d+) msgs", text) == SMOKE_MESSAGES
    assert 0 < figure(r"^recorded:.* = (\d+) msgs/s", text) < 1.1 * offered_rate
    assert figure(r"^drops:\s+(\d+)", text) == 0
    assert figure(r"duplicates (\d+)", text) == 0
    assert 0.8 * bench_recorder.SMOKE["seconds"] < figure(r"^duration:\s+([\d.]+) s", text) < 60
    recorder_cores = figure(r"^CPU:\s+recorder ([\d.]+) cores", text)
    assert 0 < recorder_cores < 4  # a real figure, of at most a few cores
    assert figure(r"publishers ([\d.]+) cores", text) > 0
    # one rosbag2-layout MCAP that an independent reader and ours both read in full
    counts = bag_message_counts(bag)
    assert len(counts) == bench_recorder.SMOKE["topics"]
    assert sum(counts.values()) == SMOKE_MESSAGES
    with AnyReader([bag]) as reader:
        assert reader.message_count == SMOKE_MESSAGES
        assert {c.msgtype for c in reader.connections} == {bench_recorder.MSGTYPE}
    keys = {(m.message.header.stamp.nanosec, m.message.header.stamp.sec)
            for m in read_messages(bag)}
    share = SMOKE_MESSAGES // SMOKE_PUBLISHERS
    assert keys == {(p, s) for p in range(SMOKE_PUBLISHERS) for s in range(share)}


@pytest.mark.graph
def test_undersized_history_drops_and_the_smoke_fails(domain_id: int) -> None:
    # history 1 and bursts of 10 messages a publisher every 20 ms: a reader keeps only the last of
    # a burst it has not taken yet
    out = bench("--smoke", "--history", "1", "--tick-ms", "20", domain=domain_id)
    print(out.stdout, out.stderr)
    assert out.returncode == 1, out.stderr
    drops = figure(r"^drops:\s+(\d+)", out.stdout)
    recorded = figure(r"^recorded:\s+(\d+) msgs", out.stdout)
    assert drops > 0 and recorded + drops == SMOKE_MESSAGES


@pytest.mark.parametrize("args, message", [
    (["--topics", "1", "--publishers", "2"], "--topics (1) must be >= --publishers (2)"),
    (["--rate", "0"], "--rate must be > 0"),
    (["--history", "0"], "--history must be >= 1"),
])
@pytest.mark.graph
def test_bad_input_is_one_line(args: list[str], message: str) -> None:
    out = bench(*args, domain=1, timeout=60.0)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error: ") and message in lines[0]


def test_topics_and_shares_cover_every_message() -> None:
    config = bench_recorder.BenchConfig(rate=1001, seconds=1, publishers=3, topics=7, domain_id=1)
    assert sum(config.share(p) for p in range(3)) == config.count == 1001
    owned = [config.topic_names(p) for p in range(3)]
    assert sorted(t for names in owned for t in names) == config.topic_names()
    assert [len(names) for names in owned] == [3, 2, 2]


# ----------------------------------------------------------- the fast MCAP path, byte for byte
def _drive(w: Any, fast: bool, batches: list[list[tuple[int, int, bytes]]]) -> None:
    w.start(profile="ros2", library="test")
    schema = w.register_schema(name="a/msg/B", encoding="ros2msg", data=b"int32 x")
    channels = [w.register_channel(topic=f"/t{k}", message_encoding="cdr",
                                   schema_id=schema, metadata={"k": str(k)}) for k in range(3)]
    sequence = [0, 0, 0]
    for i, batch in enumerate(batches):
        k = i % 3
        if fast:
            w.add_messages(channels[k], sequence[k], batch)
        else:
            for n, (log, pub, data) in enumerate(batch):
                w.add_message(channel_id=channels[k], log_time=log, data=data,
                              publish_time=pub, sequence=sequence[k] + n)
        sequence[k] += len(batch)
        if i == len(batches) // 2:
            w.flush()
    w.add_metadata("rosbag2", {"serialized_metadata": "x: 1"})
    w.finish()


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
@pytest.mark.parametrize("background", [False, True])
def test_fast_mcap_path_writes_what_mcap_writes(tmp_path: Path, compression: CompressionType,
                                                background: bool) -> None:
    rng = random.Random(7)
    t = 1_700_000_000_000_000_000
    batches = []
    for i in range(300):  # batches of 1..400 messages, times not always increasing, many chunks
        batch = []
        size = rng.randint(0, 200)  # every other batch: messages of one size (the packed path)
        for _ in range(rng.randint(1, 40 if i % 3 else 400)):
            t += rng.randint(-3, 1000)
            repeat = size if i % 2 else rng.randint(1, 200)
            batch.append((t, t + 5, struct.pack("<I", rng.getrandbits(32)) * repeat))
        batches.append(batch)
    with open(tmp_path / "mcap.mcap", "wb") as f:
        _drive(Writer(f, chunk_size=32 * 1024, compression=compression), False, batches)
    with open(tmp_path / "fast.mcap", "wb") as f:
        fast = McapFile(f, 32 * 1024, compression, background=background)
        _drive(fast, True, batches)
        fast.wait()
        fast.stop()
    with open(tmp_path / "mcap.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    statistics = summary.statistics if summary is not None else None
    assert statistics is not None
    assert statistics.chunk_count > 10 and statistics.message_count == sum(map(len, batches))
    assert (tmp_path / "fast.mcap").read_bytes() == (tmp_path / "mcap.mcap").read_bytes()


# ----------------------------------------------------------- the recorder's reader thread
@pytest.mark.graph
def test_reader_thread_records_then_reports_a_failed_write(tmp_path: Path, domain_id: int) -> None:
    """Messages taken by the reader thread land in the bag with DDS arrival times, even when they
    are taken at once; a write that fails in that thread (here: the bag closed under it) surfaces
    from drain() as BagError."""
    import threading
    import time

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from bringup_scripts.bags.files import BagError
    from bringup_scripts.bags.recorder import Recorder, drain
    from bringup_scripts.bags.writer import BagWriter
    from swarm_ros import qos

    dds.configure(domain_id)
    writer = BagWriter(tmp_path / "bag")
    context = Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    nodes: list[Any] = []
    release = threading.Event()

    def hold_the_first(topic: str, data: bytes) -> None:  # runs in the reader thread
        release.wait(timeout=10.0)

    try:
        recorder = Recorder(writer, {"/odom": bench_recorder.MSGTYPE}, reader_thread=True,
                            on_message=hold_the_first, context=context)
        talker = rclpy.create_node("talker", context=context)
        nodes += [recorder, talker]
        executor.add_node(recorder)
        pub = talker.create_publisher(Odometry, "/odom", qos.STATE)
        deadline = time.monotonic() + 20.0
        while recorder.unmatched() or pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "no match"
            executor.spin_once(timeout_sec=0.02)
        sent_ns = []
        for _ in range(50):  # the thread takes the first, holds, then takes the rest at once
            sent_ns.append(time.time_ns())
            pub.publish(Odometry())
            time.sleep(0.002)
        release.set()
        while recorder.received < 50:
            assert time.monotonic() < deadline, f"only {recorder.received} of 50 taken"
            executor.spin_once(timeout_sec=0.02)
        drain(executor, recorder, quiet_s=0.1, max_s=2.0)  # nothing wrong yet
        writer.close()
        logged = [m.log_time_ns for m in read_messages(tmp_path / "bag")]
        assert len(logged) == 50
        # arrival times, not take times: each after its publish, spread like the publishes
        assert all(t >= s for s, t in zip(sent_ns, logged, strict=True))
        # (all but the first were taken in one batch: their take times would be microseconds apart)
        assert logged[-1] - logged[1] > 0.5 * (sent_ns[-1] - sent_ns[1])
        pub.publish(Odometry())  # taken by the thread, written to a closed bag
        with pytest.raises(BagError, match="closed"):
            drain(executor, recorder, quiet_s=0.3, max_s=5.0)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        writer.close()


# ----------------------------------------------------------- registering many topics at once
def test_deferred_metadata_one_rewrite_and_the_crash_contract(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """Inside deferred_metadata() add_topic leaves metadata.yaml alone (one rewrite at the end, so
    registering N topics costs O(N)); a message of a topic registered in the block still finds it
    listed in metadata.yaml before it reaches the MCAP; the parsed QoS is what metadata.yaml holds."""
    import yaml

    from bringup_scripts.bags.writer import BagWriter, qos_profile_yaml

    def listed() -> list[str]:
        info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
        return [t["topic_metadata"]["name"]
                for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]]

    writer = BagWriter(tmp_path / "bag")
    rewrites: list[list[str]] = []
    original = writer._write_metadata

    def counting() -> None:
        original()
        rewrites.append(listed())

    monkeypatch.setattr(writer, "_write_metadata", counting)
    writer.add_topic("/first", "geometry_msgs/msg/Twist")
    assert rewrites == [["/first"]]  # outside a block: at once
    with writer.deferred_metadata():
        for k in range(20):
            writer.add_topic(f"/t{k}", "geometry_msgs/msg/Twist",
                             qos_profiles_yaml=qos_profile_yaml(depth=k + 1))
        assert len(rewrites) == 1 and listed() == ["/first"]
        writer.write("/t3", 1000, b"\x00\x01\x00\x00" + bytes(48))  # listed before it is written
        assert len(rewrites) == 2 and "/t3" in listed()
        writer.add_topic("/late", "nav_msgs/msg/Odometry")
        assert len(rewrites) == 2
    assert len(rewrites) == 3 and listed() == ["/first", *(f"/t{k}" for k in range(20)), "/late"]
    with writer.deferred_metadata():
        pass  # nothing registered: no rewrite
    assert len(rewrites) == 3
    writer.close()
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]}
    assert qos["/t4"] == yaml.safe_load(qos_profile_yaml(depth=5)) and qos["/first"] == []
