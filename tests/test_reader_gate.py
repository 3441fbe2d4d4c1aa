"""The reader gate (swarm_ros/reader_gate.py): a topic goes to DDS only while a DDS reader reads
it, and a reader that appears in the middle of a run gets every later message."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from swarm_ros import dds
from swarm_ros.reader_gate import NOT_GATED, ReaderGate

ROOT = Path(__file__).resolve().parents[1]


class _Handle:
    def __init__(self) -> None:
        self.readers = 0

    def get_subscription_count(self) -> int:
        return self.readers


class _Publisher:
    """What a gate needs of an rclpy publisher: a topic, a handle that counts readers, a write."""

    def __init__(self, topic: str) -> None:
        self.topic_name, self.handle = topic, _Handle()
        self.written: list[Any] = []
        self.publish = self.written.append


class _Node:
    def __init__(self, *publishers: _Publisher) -> None:
        self.publishers = list(publishers)


def test_a_write_goes_to_dds_only_while_a_reader_is_matched_and_the_tap_gets_all() -> None:
    odom, rosout = _Publisher("/f1/odom"), _Publisher("/rosout")
    gate = ReaderGate()
    assert gate.connect([_Node(odom, rosout)]) == 1 and "/rosout" in NOT_GATED
    tapped: list[Any] = []
    dds_write = odom.publish
    odom.publish = lambda msg: (tapped.append(msg), dds_write(msg))  # a tap over the gate
    odom.publish(b"before the first tick")  # nothing read yet: as without a gate
    gate.refresh()  # tick 1: no reader
    odom.publish(b"t1")
    odom.handle.readers = 1  # a reader matches during tick 1 ...
    odom.publish(b"t1 later")  # ... and gets the tick's rest from the next tick on
    gate.refresh()  # tick 2
    odom.publish(b"t2")
    odom.handle.readers = 0
    gate.refresh()  # tick 3: the reader is gone
    odom.publish(b"t3")
    assert odom.written == [b"before the first tick", b"t2"]
    assert tapped == [b"before the first tick", b"t1", b"t1 later", b"t2", b"t3"]
    assert (gate.written, gate.skipped, gate.unread) == (2, 3, ["/f1/odom"])


def _raw_subscriber(context: Any, topic: str, msg_type: type, got: list[bytes]) -> Any:
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    node = rclpy.create_node("late_reader", context=context)
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(msg_type, topic, got.append, profile, raw=True)
    return node


@pytest.mark.graph
def test_a_reader_that_appears_mid_run_gets_every_later_message(tmp_path: Path,
                                                                domain_id: int) -> None:
    """``/f2/formation_error`` has no DDS reader in a default run (the recorder takes it from
    the tap): a reader in another process, subscribing 2 s into a paced lockstep run, gets every
    message from its first on, the same bytes the bag holds, and the bag is whole."""
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from bringup_scripts.bags.reader import read_raw
    from swarm_ros.convert import raw_stamp_ns

    topic, duration = "/f2/formation_error", 6.0
    dds.configure(domain_id)
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Any] = []
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
         "--speed", "1", "--duration", f"{duration:g}", "--out", str(tmp_path), "--name", "late",
         "--quiet", "--json"], env=dds.environment(domain_id), cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    got: list[bytes] = []
    try:
        ticks: list[bytes] = []
        clock = rclpy.create_node("clock_watch", context=context)
        nodes.append(clock)
        clock.create_subscription(Clock, "/clock", ticks.append, 10, raw=True)
        executor.add_node(clock)
        deadline = time.monotonic() + 240.0
        while not (ticks and (raw_stamp_ns(ticks[-1]) or 0) >= 2_000_000_000):
            assert proc.poll() is None, f"the run ended early: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, "the run did not reach t = 2 s"
            executor.spin_once(timeout_sec=0.05)
        subscribed_ns = raw_stamp_ns(ticks[-1]) or 0
        reader = _raw_subscriber(context, topic, Vector3Stamped, got)
        nodes.append(reader)
        executor.add_node(reader)
        while proc.poll() is None:
            assert time.monotonic() < deadline, "the run did not end"
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):  # what is still on its way
            executor.spin_once(timeout_sec=0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        stderr = proc.communicate()[1]
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert proc.returncode == 0, stderr[-2000:]
    recorded = [m.data for m in read_raw(tmp_path / "late") if m.topic == topic]
    assert len(recorded) >= int(duration * 50)  # the bag is whole: a message every tick but t = 0
    assert got, "the late reader got nothing"
    first = raw_stamp_ns(got[0])
    assert first is not None and first >= subscribed_ns
    later = [d for d in recorded if (raw_stamp_ns(d) or 0) >= first]
    assert [bytes(d) for d in got] == [bytes(d) for d in later], \
        "the late reader missed or reordered messages after its first"
    print(f"subscribed at t = {subscribed_ns / 1e9:.2f} s, first message t = {first / 1e9:.2f} s,"
          f" then {len(got)} of {len(recorded)} messages, every later one")
