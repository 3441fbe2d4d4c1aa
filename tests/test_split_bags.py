"""Bags split into several MCAP files, as rosbag2 writes them (``--max-bag-size``), and ``swarm info``.

The committed golden bag (one file) is cut into files with mcap's own Writer, each file
registering the topics in its own order (so channel and schema ids differ between files, as in
rosbag2's splits), and metadata.yaml listing them: every reader must give what it gives for the
original. No DDS.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer
from rosbags.highlevel import AnyReader

from bringup_scripts import cli
from bringup_scripts.bags import info as bag_info
from bringup_scripts.bags.files import BagError, bag_files
from bringup_scripts.bags.reader import (
    RawMessage,
    bag_message_counts,
    bag_topics,
    read_messages,
    read_raw,
)
from bringup_scripts.bags.recover import recover_bag
from bringup_scripts.bags.writer import BagWriter
from bringup_scripts.report import metrics as report

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "bags" / "golden" / "triangle"
GOLDEN_META = yaml.safe_load((GOLDEN / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
# its first and last log times (the golden bags are re-recorded at times: nothing hard-coded)
START_NS = GOLDEN_META["starting_time"]["nanoseconds_since_epoch"]
END_NS = START_NS + GOLDEN_META["duration"]["nanoseconds"]
CUT_NS = (START_NS + END_NS) // 2  # the midpoint


def golden_messages() -> list[RawMessage]:
    return list(read_raw(GOLDEN))


def as_rows(messages: Sequence[RawMessage]) -> list[tuple[str, str, int, bytes]]:
    return [(m.topic, m.msgtype, m.log_time_ns, m.data) for m in messages]


def write_split(dst: Path, parts: Sequence[Sequence[RawMessage]], *, names: Sequence[str] | None = None,
                metadata: bool = True, state: str = "closed", chunk_size: int = 1 << 20) -> list[Path]:
    """A bag at ``dst`` of the golden bag's topics in ``len(parts)`` MCAP files, file k holding
    ``parts[k]`` in the order given; metadata.yaml (unless not ``metadata``) lists the files and
    says ``state``. Returns the files' paths."""
    dst.mkdir()
    names = list(names or [f"{dst.name}_{k}.mcap" for k in range(len(parts))])
    with open(GOLDEN / "triangle_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    channels = sorted(summary.channels.values(), key=lambda c: c.id)
    meta = yaml.safe_load((GOLDEN / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    paths, entries = [], []
    for k, (name, part) in enumerate(zip(names, parts, strict=True)):
        path = dst / name
        with open(path, "wb") as out:
            w = Writer(out, chunk_size=chunk_size)
            w.start(profile="ros2", library="test_split_bags")
            # every other file registers the topics backwards: other channel and schema ids
            order = channels if k % 2 == 0 else channels[::-1]
            schema_ids: dict[int, int] = {}
            ids: dict[str, int] = {}
            for c in order:
                if c.schema_id not in schema_ids:
                    s = summary.schemas[c.schema_id]
                    schema_ids[c.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                ids[c.topic] = w.register_channel(c.topic, c.message_encoding,
                                                  schema_ids[c.schema_id], c.metadata)
            for m in part:
                w.add_message(ids[m.topic], m.log_time_ns, m.data, m.log_time_ns)
            w.finish()
        paths.append(path)
        times = [m.log_time_ns for m in part]
        entries.append({"path": name,
                        "starting_time": {"nanoseconds_since_epoch": min(times, default=0)},
                        "duration": {"nanoseconds": max(times, default=0) - min(times, default=0)},
                        "message_count": len(part)})
    if metadata:
        counts: dict[str, int] = {}
        for part in parts:
            for m in part:
                counts[m.topic] = counts.get(m.topic, 0) + 1
        for t in info["topics_with_message_count"]:
            t["message_count"] = counts.get(t["topic_metadata"]["name"], 0)
        info.update(relative_file_paths=names, files=entries,
                    message_count=sum(len(p) for p in parts), custom_data={"slipswarm_bag_state": state})
        (dst / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return paths


def split_in_two(dst: Path, **kw: Any) -> list[Path]:
    messages = golden_messages()
    return write_split(dst, [[m for m in messages if m.log_time_ns < CUT_NS],
                             [m for m in messages if m.log_time_ns >= CUT_NS]], **kw)


def file_count(path: Path) -> int:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary.statistics.message_count


def approx_tree(value: Any) -> Any:
    """``value`` with every float wrapped in pytest.approx (tight, tolerant of the last bits)."""
    if isinstance(value, dict):
        return {k: approx_tree(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [approx_tree(v) for v in value]
    if isinstance(value, float):
        return pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True)
    return value


def listify(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: listify(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [listify(v) for v in value]
    return value


# ------------------------------------------------------------------------------- reading
def test_a_split_bag_reads_as_the_whole(tmp_path: Path) -> None:
    bag = tmp_path / "split"
    paths = split_in_two(bag)
    whole = golden_messages()
    n0, n1 = file_count(paths[0]), file_count(paths[1])
    assert n0 > 1000 and n1 > 1000 and n0 + n1 == len(whole)  # really two halves
    with open(paths[0], "rb") as f0, open(paths[1], "rb") as f1:  # really other channel ids
        ids0 = {c.topic: c.id for c in make_reader(f0).get_summary().channels.values()}
        ids1 = {c.topic: c.id for c in make_reader(f1).get_summary().channels.values()}
    assert ids0.keys() == ids1.keys() and ids0 != ids1

    assert bag_files(bag) == paths
    assert as_rows(read_raw(bag)) == as_rows(whole)
    odom = ["/f2/odom", "/leader/reference"]
    assert as_rows(read_raw(bag, odom)) == as_rows(read_raw(GOLDEN, odom))
    assert bag_topics(bag) == bag_topics(GOLDEN)
    assert bag_message_counts(bag) == bag_message_counts(GOLDEN)
    typed = [(m.topic, m.log_time_ns, m.message.pose.pose.position.x)
             for m in read_messages(bag, ["/f3/odom"])]
    assert len(typed) == bag_message_counts(GOLDEN)["/f3/odom"] > 100 and typed[-1][1] == END_NS
    assert typed == [(m.topic, m.log_time_ns, m.message.pose.pose.position.x)
                     for m in read_messages(GOLDEN, ["/f3/odom"])]
    with AnyReader([bag]) as r:  # an independent reader of split bags agrees on the files
        assert [(c.topic, t, bytes(d)) for c, t, d in r.messages()] == \
            [(m.topic, m.log_time_ns, m.data) for m in whole]


def test_report_of_a_split_bag_equals_the_original(tmp_path: Path) -> None:
    bag = tmp_path / "split"
    split_in_two(bag)
    whole = report.compute(GOLDEN)
    split = report.compute(bag)
    assert whole["duration_s"] == pytest.approx((END_NS - START_NS) / 1e9, rel=1e-9, abs=1e-12)
    assert split["duration_s"] == pytest.approx(whole["duration_s"], rel=1e-9, abs=1e-12)
    assert split.pop("bag") == str(bag) and whole.pop("bag") == str(GOLDEN)
    assert listify(split) == approx_tree(listify(whole))
    assert f"({whole['duration_s']:.1f} s simulated)" in report.format_text(report.compute(bag))


def test_overlapping_files_merge_in_log_time_order_stably(tmp_path: Path) -> None:
    """Files need not follow each other in time: message i into file i % 2 (so both span the
    whole bag's time). The result is log-time order, a tie in the first file's order before the second."""
    whole = golden_messages()
    parts = [whole[0::2], whole[1::2]]
    bag = tmp_path / "interleaved"
    write_split(bag, parts)
    tagged = [(m.log_time_ns, k, i) for k, part in enumerate(parts) for i, m in enumerate(part)]
    expected = [parts[k][i] for _, k, i in sorted(tagged)]
    assert expected != parts[0] + parts[1] and expected != whole  # ties really are reordered
    assert as_rows(read_raw(bag)) == as_rows(expected)
    assert bag_message_counts(bag) == bag_message_counts(GOLDEN)


def test_files_without_metadata_in_numeric_order(tmp_path: Path) -> None:
    """Without metadata.yaml, ``x_10.mcap`` comes after ``x_9.mcap``: eleven slices of the golden
    bag by message count, so consecutive files share a log time (a tick's messages cut in two);
    a tie keeps the files' order, which only numeric order makes the original order."""
    whole = golden_messages()
    bounds = [len(whole) * k // 11 for k in range(12)]
    bounds[10] = next(i for i in range(bounds[10], len(whole))  # cut inside a tick
                      if whole[i].log_time_ns == whole[i - 1].log_time_ns
                      and whole[i + 1].log_time_ns == whole[i].log_time_ns)
    parts = [whole[a:b] for a, b in zip(bounds, bounds[1:], strict=False)]
    assert parts[9][-1].log_time_ns == parts[10][0].log_time_ns
    bag = tmp_path / "x"
    write_split(bag, parts, metadata=False)
    names = [p.name for p in bag_files(bag)]
    assert names == [f"x_{k}.mcap" for k in range(11)]
    assert sorted(names) != names  # a lexical sort would not do
    assert as_rows(read_raw(bag)) == as_rows(whole)

    assert recover_bag(bag) == len(whole)  # no metadata.yaml: recovery writes one, in order
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == names
    assert [f["message_count"] for f in meta["files"]] == [len(p) for p in parts]
    assert meta["message_count"] == len(whole)
    assert as_rows(read_raw(bag)) == as_rows(whole)


def test_files_written_by_bag_writer_and_a_type_conflict(tmp_path: Path) -> None:
    """Two bags of BagWriter's, their files put into one directory as ``c_0`` and ``c_1``, read as
    one bag; a topic with another type in the second file is one BagError naming both files."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    twist, clock = "geometry_msgs/msg/Twist", "rosgraph_msgs/msg/Clock"
    msg = ts.serialize_cdr(ts.types[twist](linear=ts.types["geometry_msgs/msg/Vector3"](
        x=1.0, y=0.0, z=0.0), angular=ts.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
        twist)
    for name, start in (("a", 0), ("b", 100)):
        with BagWriter(tmp_path / name) as w:
            w.add_topic("/cmd", twist)
            w.write_batch("/cmd", [(start + i, msg) for i in range(50)])
    (tmp_path / "c").mkdir()
    shutil.copy(tmp_path / "a" / "a_0.mcap", tmp_path / "c" / "c_0.mcap")
    shutil.copy(tmp_path / "b" / "b_0.mcap", tmp_path / "c" / "c_1.mcap")
    assert [m.log_time_ns for m in read_raw(tmp_path / "c")] == \
        list(range(50)) + list(range(100, 150))
    assert bag_message_counts(tmp_path / "c") == {"/cmd": 100}

    with BagWriter(tmp_path / "d") as w:
        w.add_topic("/cmd", clock)
    shutil.copy(tmp_path / "d" / "d_0.mcap", tmp_path / "c" / "c_2.mcap")
    with pytest.raises(BagError, match=r"/cmd is geometry_msgs/msg/Twist in c_0.mcap but "
                                       r"rosgraph_msgs/msg/Clock in c_2.mcap"):
        bag_topics(tmp_path / "c")


def test_replay_publishes_the_messages_of_both_files(tmp_path: Path) -> None:
    """What ``swarm replay`` publishes (its playing loop, with publishers that only record)."""
    from bringup_scripts.bags.replay import ReplayOptions, _play_once, select_topics

    class Recorder:
        def __init__(self, topic: str, out: list[tuple[str, bytes]]) -> None:
            self.topic, self.out = topic, out

        def publish(self, data: bytes) -> None:
            self.out.append((self.topic, data))

    bag = tmp_path / "split"
    split_in_two(bag)
    options = ReplayOptions(rate=1e6)  # the bag's seconds in microseconds
    chosen = select_topics(bag_topics(bag), options)
    published: list[tuple[str, bytes]] = []
    times: list[int] = []
    count = _play_once(bag, chosen, {t: Recorder(t, published) for t in chosen}, None, options,
                       threading.Event(), lambda _topic, t: times.append(t))
    expected = [(m.topic, m.data) for m in read_raw(GOLDEN, chosen)]
    assert count == len(published) == len(expected) > 10_000
    assert published == expected
    assert min(times) == START_NS < CUT_NS < max(times) == END_NS


# ------------------------------------------------------------------------------ failures
def test_a_missing_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "split"
    split_in_two(bag)
    (bag / "split_1.mcap").unlink()
    for reader in (lambda b: list(read_raw(b)), bag_topics, bag_message_counts, recover_bag,
                   bag_info.describe):
        with pytest.raises(BagError, match=r"missing split_1\.mcap, listed in metadata\.yaml"):
            reader(bag)
    for command in (["report", str(bag)], ["info", str(bag)], ["info", str(bag), "--json"]):
        assert cli.main(command) == 2
        out, err = capsys.readouterr()
        assert out == ""
        assert err.count("\n") == 1 and err.startswith("swarm: error: ")
        assert "split_1.mcap" in err and "Traceback" not in err
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "notes.txt").write_text("not a bag")
    (tmp_path / "sqlite").mkdir()  # a bag of rosbag2's other storage
    (tmp_path / "sqlite" / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "storage_identifier": "sqlite3", "relative_file_paths": ["sqlite_0.db3"]}}))
    for path, says in ((tmp_path / "plain", "not a bag"), (tmp_path / "nowhere", "no such bag"),
                       (tmp_path / "plain" / "notes.txt", "not a bag directory"),
                       (tmp_path / "sqlite", "storage 'sqlite3'; only MCAP bags")):
        assert cli.main(["info", str(path)]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1 and says in err, err


# ------------------------------------------------------------------------------ recovery
def test_recover_a_split_bag_whose_second_file_was_cut(tmp_path: Path) -> None:
    whole = golden_messages()
    bag = tmp_path / "split"
    paths = split_in_two(bag, state="provisional", chunk_size=32 * 1024)  # many chunks a file
    n0 = file_count(paths[0])
    data = paths[1].read_bytes()
    paths[1].write_bytes(data[:len(data) * 6 // 10])  # the recorder died in the second file
    with pytest.raises(BagError, match="split_1.mcap.*swarm recover "):
        list(read_raw(bag))

    count = recover_bag(bag)
    assert n0 < count < len(whole)  # the first file whole, the intact chunks of the second
    assert as_rows(read_raw(bag)) == as_rows(whole[:count])
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["split_0.mcap", "split_1.mcap"]
    assert [f["message_count"] for f in meta["files"]] == [n0, count - n0]
    assert meta["message_count"] == count == sum(bag_message_counts(bag).values())
    assert meta["custom_data"] == {"slipswarm_bag_state": "recovered"}
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]} == bag_message_counts(bag)
    assert meta["starting_time"] == {"nanoseconds_since_epoch": START_NS}
    assert meta["duration"]["nanoseconds"] == whole[count - 1].log_time_ns - START_NS
    with AnyReader([bag]) as r:
        assert r.message_count == count
    assert not list(bag.glob("*.tmp"))

    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert recover_bag(bag) == count  # now a complete bag: left alone
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_recover_leaves_a_closed_split_bag_alone(tmp_path: Path) -> None:
    bag = tmp_path / "split"
    split_in_two(bag)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert recover_bag(bag) == len(golden_messages())
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


# ----------------------------------------------------------------------------- swarm info
def test_swarm_info_of_a_split_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "split"
    paths = split_in_two(bag)
    assert cli.main(["info", str(bag)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    sizes = [p.stat().st_size for p in paths]
    assert lines[0] == f"Files:             split_0.mcap  ({bag_info.size_text(sizes[0])}, " \
                       f"{file_count(paths[0])} messages)"
    assert lines[1] == f"                   split_1.mcap  ({bag_info.size_text(sizes[1])}, " \
                       f"{file_count(paths[1])} messages)"
    total = sum(p.stat().st_size for p in bag.iterdir())
    assert f"Bag size:          {bag_info.size_text(total)}" in lines
    assert "Storage id:        mcap" in lines
    n, clocks = len(golden_messages()), bag_message_counts(GOLDEN)["/clock"]
    assert f"Duration:          {bag_info.seconds_text(END_NS - START_NS)}s" in lines
    assert f"Start:             {bag_info.iso_time(START_NS)} ({bag_info.seconds_text(START_NS)})" \
        in lines
    assert f"End:               {bag_info.iso_time(END_NS)} ({bag_info.seconds_text(END_NS)})" in lines
    assert f"Messages:          {n}" in lines
    assert f"Topic information: Topic: /clock | Type: rosgraph_msgs/msg/Clock | Count: {clocks} | " \
           "Serialization Format: cdr" in lines
    assert sum(" | Type: " in line for line in lines) == len(bag_topics(GOLDEN))

    assert cli.main(["info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(f["path"], f["size_bytes"]) for f in info["files"]] == \
        [("split_0.mcap", sizes[0]), ("split_1.mcap", sizes[1])]
    assert info["files"][0]["end_ns"] < CUT_NS <= info["files"][1]["start_ns"]
    assert info["size_bytes"] == total
    assert info["duration_ns"] == END_NS - START_NS and info["start_ns"] == START_NS
    assert info["duration_s"] == pytest.approx((END_NS - START_NS) / 1e9, rel=1e-12)
    assert info["end_iso"] == bag_info.iso_time(END_NS)
    assert info["message_count"] == n == sum(f["message_count"] for f in info["files"])
    assert {t["name"]: t["message_count"] for t in info["topics"]} == bag_message_counts(GOLDEN)
    assert {t["name"]: t["type"] for t in info["topics"]} == bag_topics(GOLDEN)
    assert {t["serialization_format"] for t in info["topics"]} == {"cdr"}


def test_swarm_info_of_the_golden_bag_agrees_with_its_metadata() -> None:
    info = bag_info.describe(GOLDEN)
    meta = GOLDEN_META
    assert [f.name for f in info.files] == meta["relative_file_paths"]
    assert info.message_count == meta["message_count"]
    assert info.start_ns == meta["starting_time"]["nanoseconds_since_epoch"]
    assert info.duration_ns == meta["duration"]["nanoseconds"]
    assert info.ros_distro == meta["ros_distro"] and info.storage_id == meta["storage_identifier"]
    assert {t.name: t.message_count for t in info.topics} == \
        {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}


def test_info_times_and_sizes() -> None:
    assert bag_info.seconds_text(1_797_225_900_123_456_789) == "1797225900.123456789"
    assert bag_info.seconds_text(5) == "0.000000005"
    assert bag_info.iso_time(1_797_225_900_123_999_999) == "2026-12-14T05:25:00.123+00:00"
    assert [bag_info.size_text(n) for n in (0, 1023, 1024, 1536, 5 * 2**20, 3 * 2**40, 2**52)] == \
        ["0 B", "1023 B", "1.0 KiB", "1.5 KiB", "5.0 MiB", "3.0 TiB", "4096.0 TiB"]


@pytest.mark.parametrize("command", ["info", "report"])
def test_a_closed_pipe_ends_the_command_quietly(command: str) -> None:
    """``swarm report BAG | head -1``: the reader is gone before the command writes; no
    traceback, exit 0."""
    proc = subprocess.Popen([sys.executable, "-m", "bringup_scripts.cli", command, str(GOLDEN)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # as head does once it has its line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
