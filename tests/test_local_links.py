"""In-process links between a robot's own nodes (swarm_ros/local_links.py), in real rclpy
contexts: what moves out of DDS, what stays, what arrives, and what a full queue drops."""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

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
