"""In-process links between a robot's own nodes (swarm_ros/local_links.py), in real rclpy
contexts: what moves out of DDS, what stays, what arrives, and what a full queue drops."""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

TOPOLOGIES = Path(__file__).resolve().parents[1] / "bringup_scripts" / "topologies"
pytestmark = pytest.mark.graph


@pytest.fixture
def contexts(domain_id: int) -> Iterator[Callable[[], Any]]:
    """rclpy contexts on this test's domain, shut down at the end."""
    import rclpy
    from rclpy.context import Context

    made: list[Any] = []

    def make() -> Any:
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
        made.append(context)
        return context

    yield make
    for context in made:
        rclpy.try_shutdown(context=context)


def _spin_until(executor: Any, done: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, what
        executor.spin_once(timeout_sec=0.02)


def test_local_readers_leave_dds_and_hear_every_publication_once(contexts: Any) -> None:
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message, serialize_message

    from swarm_ros.local_links import LocalLinks

    here, elsewhere = contexts(), contexts()
    plant = rclpy.create_node("plant", namespace="r1", context=here)
    controller = rclpy.create_node("controller", namespace="r1", context=here)
    odom_pub = plant.create_publisher(Odometry, "odom", 10)
    typed_pub = plant.create_publisher(Vector3Stamped, "slip_true", 10)
    raw_got: list[bytes] = []
    typed_got: list[Any] = []
    info_got: list[Any] = []
    controller.create_subscription(Odometry, "odom", raw_got.append, 10, raw=True)
    controller.create_subscription(Vector3Stamped, "slip_true", typed_got.append, 10)
    controller.create_subscription(Vector3Stamped, "slip_true",
                                   lambda msg, info: info_got.append(msg), 10)  # wants MessageInfo
    controller.create_subscription(Odometry, "/r2/odom", raw_got.append, 10, raw=True)  # no local writer
    neighbour = rclpy.create_node("observer", namespace="r2", context=here)  # another robot
    heard: list[bytes] = []
    neighbour.create_subscription(Odometry, "/r1/odom", heard.append, 10, raw=True)
    recorder = rclpy.create_node("recorder", context=elsewhere)
    recorded: list[bytes] = []
    recorder.create_subscription(Odometry, "/r1/odom", recorded.append, 10, raw=True)

    links = LocalLinks()
    assert links.connect([plant, controller, neighbour]) == 2
    assert links.topics == ["/r1/odom", "/r1/slip_true"]
    assert sorted(s.topic_name for s in controller.subscriptions) == ["/r1/slip_true", "/r2/odom"]
    assert [s.topic_name for s in neighbour.subscriptions] == ["/r1/odom"]  # between robots: DDS

    # (rclpy 7.1's EventsExecutor cannot call a callback that takes a MessageInfo)
    executor, remote = SingleThreadedExecutor(context=here), EventsExecutor(context=elsewhere)
    for node in (plant, controller, neighbour):
        executor.add_node(node)
    remote.add_node(recorder)
    try:
        _spin_until(executor, lambda: odom_pub.get_subscription_count() == 2
                    and typed_pub.get_subscription_count() == 1, "DDS readers never matched")
        odom = Odometry()
        odom.pose.pose.position.x = 1.5
        slip = Vector3Stamped()
        slip.vector.x = 1.25
        odom_pub.publish(serialize_message(odom))  # raw CDR, as the nodes publish
        typed_pub.publish(slip)  # a message object
        assert raw_got == [] and typed_got == []  # never inside the publisher's own call
        assert links.deliver() == 2
        assert links.deliver() == 0
        assert deserialize_message(raw_got[0], Odometry).pose.pose.position.x == 1.5
        assert [m.vector.x for m in typed_got] == [1.25]
        _spin_until(executor, lambda: len(info_got) == 1 and len(heard) == 1,
                    "the MessageInfo reader and the other robot's reader (on DDS)")
        _spin_until(remote, lambda: len(recorded) == 1, "the other process's reader (on DDS)")
        time.sleep(0.2)
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        assert len(raw_got) == 1 and len(typed_got) == 1  # once: not also through DDS
    finally:
        executor.shutdown()
        remote.shutdown()


def test_a_full_queue_drops_its_oldest_as_keep_last(contexts: Any) -> None:
    import rclpy
    from geometry_msgs.msg import Vector3Stamped

    from swarm_ros.local_links import LocalLinks

    here = contexts()
    node = rclpy.create_node("both", context=here)
    pub = node.create_publisher(Vector3Stamped, "/x", 10)
    deep: list[float] = []
    shallow: list[float] = []
    node.create_subscription(Vector3Stamped, "/x", lambda m: deep.append(m.vector.x), 10)
    node.create_subscription(Vector3Stamped, "/x", lambda m: shallow.append(m.vector.x), 2)
    links = LocalLinks()
    assert links.connect([node]) == 2
    for k in range(5):
        msg = Vector3Stamped()
        msg.vector.x = float(k)
        pub.publish(msg)
    assert links.deliver() == 5 + 2
    assert deep == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert shallow == [3.0, 4.0]
    assert (links.delivered, links.dropped) == (7, 3)


def test_what_a_callback_publishes_is_delivered_in_the_same_turn(contexts: Any) -> None:
    import rclpy
    from std_msgs.msg import Int32

    from swarm_ros.local_links import LocalLinks

    here = contexts()
    node = rclpy.create_node("chain", context=here)
    first = node.create_publisher(Int32, "/a", 10)
    second = node.create_publisher(Int32, "/b", 10)
    order: list[str] = []

    def on_a(msg: Any) -> None:
        order.append(f"a{msg.data}")
        second.publish(Int32(data=msg.data * 10))

    node.create_subscription(Int32, "/a", on_a, 10)
    node.create_subscription(Int32, "/b", lambda m: order.append(f"b{m.data}"), 10)
    links = LocalLinks()
    links.connect([node])
    first.publish(Int32(data=1))
    first.publish(Int32(data=2))
    assert links.deliver() == 4
    assert order == ["a1", "a2", "b10", "b20"]  # publication order


@pytest.mark.parametrize("mode", ["delay_aware", "ordered"])
def test_each_robot_answers_its_odometry_before_the_next_robot_moves(contexts: Any, mode: str) -> None:
    """The triangle's nodes, built as a host builds them: on every tick each robot's plant,
    observer and controller run in turn (odometry, then the command and the slip estimate that
    answer it) before the next robot's plant, so a robot's answer never waits for the rest of its
    process. Order read from the DDS writers' source timestamps of ``odom`` and ``slip_estimate``.

    The ordered observer answers with its upstream's estimate of the same tick (docs/observer.md),
    so a follower's answer waits for the leader's odometry of the tick, which the local links
    deliver in publication order, after every plant of the host has moved: there each robot
    answers after its own odometry, and the robots answer in the graph's order."""
    import dataclasses

    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    from bringup_scripts.bringup import plan, topology_file
    from bringup_scripts.bringup.host import build_nodes
    from swarm_ros import qos
    from swarm_ros.convert import raw_stamp_ns

    topology = topology_file.load(str(TOPOLOGIES / "triangle.yaml"))
    topology = dataclasses.replace(topology, observer=(*topology.observer, ("mode", mode)))
    robots = [r.name for r in topology.robots]
    here, elsewhere = contexts(), contexts()
    host = EventsExecutor(context=here)
    nodes: list[Any] = []
    links = build_nodes(nodes, plan.plan_nodes(topology), here, host)
    probe = rclpy.create_node("probe", context=elsewhere)
    clock = probe.create_publisher(Clock, "/clock", qos.CLOCK_TICKS)
    seen: list[tuple[int, str, int]] = []  # (published at, what, stamp)

    def keep(what: str) -> Callable[[bytes, dict], None]:
        def on(data: bytes, info: dict) -> None:
            stamp = raw_stamp_ns(data)
            seen.append((info["source_timestamp"], what, -1 if stamp is None else stamp))
        return on

    probes = []
    for robot in robots:
        probes.append(probe.create_subscription(Odometry, f"/{robot}/odom", keep(f"odom {robot}"),
                                                100, raw=True))
        probes.append(probe.create_subscription(Vector3Stamped, f"/{robot}/slip_estimate",
                                                keep(f"answer {robot}"), 100, raw=True))
    outside = SingleThreadedExecutor(context=elsewhere)  # MessageInfo callbacks
    outside.add_node(probe)

    def spin_both() -> None:
        host.spin_once(timeout_sec=0.01)
        links.deliver()
        outside.spin_once(timeout_sec=0.01)

    def matched() -> bool:
        return (all(s.get_publisher_count() > 0 for n in nodes for s in n.subscriptions)
                and all(s.get_publisher_count() > 0 for s in probes))

    try:
        deadline = time.monotonic() + 20.0
        while not matched():
            assert time.monotonic() < deadline, "the triangle's nodes and the probe never matched"
            spin_both()
        ticks = 12
        for k in range(ticks):
            tick = Clock()
            tick.clock.sec, tick.clock.nanosec = divmod(k * 20_000_000, 1_000_000_000)
            clock.publish(tick)
            for _ in range(5):
                spin_both()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(seen) < 2 * len(robots) * (ticks - 4):
            spin_both()
        by_tick: dict[int, list[tuple[int, str]]] = {}
        for published, what, stamp in seen:
            by_tick.setdefault(stamp, []).append((published, what))
        interleaved = [w for r in robots for w in (f"odom {r}", f"answer {r}")]
        complete = {t: [w for _, w in sorted(got)] for t, got in by_tick.items()
                    if len(got) == len(interleaved)}
        assert len(complete) >= 4, f"too few ticks answered by every robot: {sorted(by_tick)}"
        for stamp, order in sorted(complete.items()):
            if mode == "ordered":
                assert all(order.index(f"answer {r}") > order.index(f"odom {r}") for r in robots)
                assert [w for w in order if w.startswith("answer")] == [
                    f"answer {r}" for r in robots], f"tick {stamp} ns: {order}"
            else:
                assert order == interleaved, f"tick {stamp} ns: {order}"
    finally:
        host.shutdown()
        outside.shutdown()
        for node in nodes:
            node.destroy_node()
