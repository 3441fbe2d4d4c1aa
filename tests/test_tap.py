"""Host taps (swarm_ros/tap.py): a host's publications handed to the recorder through a pipe."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from swarm_ros import dds
from swarm_ros.tap import NOT_TAPPED, Tap, TapReader

ROOT = Path(__file__).resolve().parents[1]


class _Publisher:
    """What a Tap needs of an rclpy publisher: topic, type, a publish to wrap."""

    def __init__(self, topic: str, msg_type: type) -> None:
        self.topic_name, self.msg_type = topic, msg_type
        self.sent: list[Any] = []
        self.publish = self.sent.append


class _Node:
    def __init__(self, *publishers: _Publisher) -> None:
        self.publishers = list(publishers)


class _Collected:
    def __init__(self) -> None:
        self.items: list[tuple[str, str, bytes]] = []

    def __call__(self, items: list[tuple[str, str, bytes]]) -> None:
        self.items.extend(items)


def _odometry() -> type:
    from nav_msgs.msg import Odometry

    return Odometry


def test_every_publication_arrives_once_in_order_and_still_goes_to_dds() -> None:
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import deserialize_message, serialize_message

    odom = _Publisher("/r1/odom", _odometry())
    slip = _Publisher("/r1/slip_estimate", Vector3Stamped)
    events = _Publisher("/parameter_events", Vector3Stamped)  # never tapped
    read_end, write_end = os.pipe()
    tap = Tap(write_end)
    assert tap.connect([_Node(odom, events), _Node(slip)]) == {
        "/r1/odom": "nav_msgs/msg/Odometry", "/r1/slip_estimate": "geometry_msgs/msg/Vector3Stamped"}
    assert "/parameter_events" in NOT_TAPPED
    got = _Collected()
    reader = TapReader(read_end, got)
    message = Vector3Stamped()
    message.vector.x = 2.5
    raw = serialize_message(_odometry()())
    odom.publish(raw)  # raw CDR, as the nodes publish their hot topics
    slip.publish(message)  # a message object: serialized for the tap
    odom.publish(raw)
    assert odom.sent == [raw, raw] and slip.sent == [message]  # DDS still gets each one
    tap.flush()
    tap.close()
    reader.join(10.0)
    assert reader.error is None
    assert [(t, k) for t, k, _ in got.items] == [
        ("/r1/odom", "nav_msgs/msg/Odometry"), ("/r1/slip_estimate", "geometry_msgs/msg/Vector3Stamped"),
        ("/r1/odom", "nav_msgs/msg/Odometry")]
    assert got.items[0][2] == raw
    assert deserialize_message(got.items[1][2], Vector3Stamped).vector.x == 2.5


def test_a_frame_split_across_reads_is_put_back_together() -> None:
    read_end, write_end = os.pipe()
    writer_side, tap_end = os.pipe()  # the tap writes here; we forward it byte by byte
    pub = _Publisher("/r1/odom", _odometry())
    tap = Tap(tap_end)
    tap.connect([_Node(pub)])
    payloads = [bytes([k]) * (100 + k) for k in range(5)]
    for p in payloads:
        pub.publish(p)
    tap.close()
    stream = b""
    while chunk := os.read(writer_side, 1 << 16):
        stream += chunk
    os.close(writer_side)
    got = _Collected()
    reader = TapReader(read_end, got)
    for k in range(len(stream)):  # the worst case: one byte a read
        os.write(write_end, stream[k:k + 1])
        if k % 97 == 0:
            time.sleep(0.001)
    os.close(write_end)
    reader.join(10.0)
    assert reader.error is None
    assert [d for _, _, d in got.items] == payloads


def test_a_tap_whose_reader_is_gone_stops_writing_without_an_error() -> None:
    read_end, write_end = os.pipe()
    pub = _Publisher("/r1/odom", _odometry())
    tap = Tap(write_end)
    tap.connect([_Node(pub)])
    os.close(read_end)
    pub.publish(b"\x00\x01\x00\x00" + b"x" * 64)
    tap.flush()  # EPIPE (SIGPIPE is ignored in Python processes)
    assert tap.broken
    pub.publish(b"\x00\x01\x00\x00")
    tap.flush()
    assert pub.sent  # DDS goes on
    tap.close()


def test_a_garbled_stream_is_reported_not_raised() -> None:
    read_end, write_end = os.pipe()
    got = _Collected()
    reader = TapReader(read_end, got)
    os.write(write_end, b"\x05\x00\x03\x00\x00\x00abc")  # a message of topic 5, never announced
    os.close(write_end)
    reader.join(10.0)
    assert reader.error is not None and "tap stream broken" in reader.error
    assert got.items == []


def _hosts_alive(domain_id: int) -> list[int]:
    """Host processes of our domain still running (the CLI waits for them after its report)."""
    alive = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes()
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"bringup_scripts.bringup.host" in cmdline and f"ROS_DOMAIN_ID={domain_id}".encode() in environ:
            alive.append(int(proc.name))
    return alive


@pytest.mark.graph
def test_a_run_records_its_hosts_through_their_taps(tmp_path: Path, domain_id: int) -> None:
    """Everything the hosts publish comes through their taps; only the supervisor's own /clock
    (one message a tick) is recorded over DDS, and its recorder's /diagnostics (one a second)
    as it makes them. With --record-over-dds, nothing is tapped."""
    def run(*extra: str) -> str:
        proc = subprocess.run(
            [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
             "--duration", "2", "--out", str(tmp_path), "--name", "run" + "".join(extra), *extra],
            capture_output=True, text=True, timeout=300, env=dds.environment(domain_id), cwd=ROOT)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stderr

    said = re.search(r"(\d+) messages \((\d+) through host taps\)", run())
    assert not _hosts_alive(domain_id), "swarm run exited before its hosts"
    assert said, "the run did not say that it recorded through taps"
    total, tapped = int(said.group(1)), int(said.group(2))
    ticks, arrays = 2 * 50 + 1, 2
    assert total - tapped == ticks + arrays  # /clock and /diagnostics only
    over_dds = run("--record-over-dds")
    assert "through host taps" not in over_dds
    assert f"{total} messages" in over_dds
