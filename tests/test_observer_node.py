"""The observer node in a real rclpy context: a silent neighbour drops out and comes back."""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from rclpy.parameter import Parameter

from formation_core.observer import from_leader_state
from swarm_ros import convert

pytestmark = pytest.mark.graph


@contextmanager
def running(make: Callable[[Any], Any]) -> Iterator[tuple[Any, Any, Any]]:
    """A node made by ``make(context)`` and a ``feeder`` node in a context of their own, on one
    executor: (node, feeder, executor); all shut down after."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = make(context)
    feeder = rclpy.create_node("feeder", context=context)
    for n in (node, feeder):
        executor.add_node(n)
    try:
        yield node, feeder, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        feeder.destroy_node()
        rclpy.try_shutdown(context=context)


def matched(executor: Any, publishers: list[Any], what: str) -> None:
    """Spin until every publisher has its subscriber (at most 20 s)."""
    deadline = time.monotonic() + 20
    while any(p.get_subscription_count() == 0 for p in publishers):
        assert time.monotonic() < deadline, f"the {what} never subscribed"
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.parametrize("mode", ["ordered", "delay_aware"])
def test_silent_neighbour_drops_out_of_the_sums_and_comes_back(domain_id: int, mode: str) -> None:
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

    from observer_node.node import ObserverNode

    with running(lambda context: ObserverNode(namespace="f1", context=context, parameter_overrides=[
            Parameter("neighbours", value=["f3"]), Parameter("leader", value="leader"),
            Parameter("neighbour_timeout_s", value=0.5), Parameter("mode", value=mode),
            # ordered: f3 counts as nearer the leader, so that it is summed (and waited for)
            Parameter("upstream", value=["f3"])])) as (observer, feeder, executor):
        clock = feeder.create_publisher(Clock, "/clock", 100)
        leader = feeder.create_publisher(Odometry, "/leader/odom", 100)
        neighbour = feeder.create_publisher(LeaderEstimateMsg, "/f3/leader_estimate", 100)
        got: list[LeaderEstimateMsg] = []
        feeder.create_subscription(LeaderEstimateMsg, "/f1/leader_estimate", got.append, 100)
        matched(executor, [leader, neighbour, clock], "observer")

        def tick(k: int, neighbour_speaks: bool) -> None:
            t = k * 0.02
            t_ns = int(round(t * 1e9))
            state = from_leader_state(t, (t, 0.0, 0.0), 1.0, 0.0)
            leader.publish(convert.odometry(t_ns, state.pose, 1.0, 0.0, "world", "leader"))
            if neighbour_speaks:  # f3 claims the leader is 1 m to the left of where it is
                wrong = from_leader_state(t, (t, 1.0, 0.0), 1.0, 0.0)
                neighbour.publish(convert.leader_estimate_msg(wrong, "world"))
            for _ in range(8):
                executor.spin_once(timeout_sec=0.002)
            clock.publish(Clock(clock=convert.to_stamp(t_ns + 20_000_000)))
            for _ in range(8):
                executor.spin_once(timeout_sec=0.002)

        for k in range(50):  # 1 s: both sources speak; f3's wrong estimate pulls y off zero
            tick(k, True)
        pulled = got[-1].y
        assert pulled > 0.01
        for k in range(50, 150):  # 2 s of silence from f3: it drops out, y returns to the leader
            tick(k, False)
        assert "f3" in observer._silent
        assert abs(got[-1].y) < 0.5 * pulled
        for k in range(150, 200):  # f3 speaks again: back in the sums
            tick(k, True)
        assert "f3" not in observer._silent
        assert got[-1].y > 0.01
        assert all(m.valid for m in got)  # an estimate at every tick, never "none"


def test_a_followers_teleported_odometry_is_refused_counted_and_never_answered(
        domain_id: int) -> None:
    """Issue 26 item 1 in a node: between true odometries, one 100 m away (finite, under the
    old 1e6 bound) is refused: not answered (no command steers the robot from it), said, and
    counted on ``refused_odometry``."""
    from geometry_msgs.msg import Twist, Vector3Stamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

    from follower_node.node import FollowerNode

    with running(lambda context: FollowerNode(namespace="f1", context=context, parameter_overrides=[
            Parameter("use_sim_time", value=True), Parameter("max_speed_m_s", value=10.0),
            Parameter("max_turn_rate_rad_s", value=100.0)])) as (follower, feeder, executor):
        clock = feeder.create_publisher(Clock, "/clock", 100)
        odom = feeder.create_publisher(Odometry, "/f1/odom", 100)
        estimate = feeder.create_publisher(LeaderEstimateMsg, "/f1/leader_estimate", 100)
        commands: list[Twist] = []
        counts: list[Vector3Stamped] = []
        feeder.create_subscription(Twist, "/f1/cmd_vel", commands.append, 100)
        feeder.create_subscription(Vector3Stamped, "/f1/refused_odometry", counts.append, 100)
        matched(executor, [odom, estimate], "follower")

        def spin() -> None:
            for _ in range(8):
                executor.spin_once(timeout_sec=0.002)

        for k in range(40):
            t = k * 0.02
            t_ns = int(round(t * 1e9))
            clock.publish(Clock(clock=convert.to_stamp(t_ns)))
            spin()
            lead = from_leader_state(t, (t, 0.0, 0.0), 1.0, 0.0)
            estimate.publish(convert.leader_estimate_msg(lead, "world"))
            odom.publish(convert.odometry(t_ns, (t - 0.4, 0.0, 0.0), 1.0, 0.0, "world", "f1"))
            spin()
            if k == 20:  # an intruder's pose, stamped between two ticks
                before = len(commands)
                odom.publish(convert.odometry(t_ns + 5_000_000, (100.0, -100.0, 0.0), 1.0, 0.0,
                                              "world", "f1"))
                spin()
                assert len(commands) == before, "the teleported odometry was answered"
        assert follower._own_odometry.count == 1
        assert len(commands) >= 35  # every true odometry answered
        assert counts and counts[-1].vector.x == 1.0


def test_a_source_whose_topic_gains_a_second_writer_leaves_the_sums_until_it_is_gone(
        domain_id: int) -> None:
    """Issue 26 item 2 for an observer: which writer sent a message cannot be told, so while
    /f3/leader_estimate has a second writer (a node of another name), f3 is out of f1's sums
    (f3's estimate 1 m off then pulls nothing), and back once that writer is gone."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

    from observer_node.node import ObserverNode

    with running(lambda context: ObserverNode(namespace="f1", context=context, parameter_overrides=[
            Parameter("neighbours", value=["f3"]), Parameter("leader", value="leader"),
            Parameter("mode", value="delay_aware")])) as (observer, feeder, executor):
        clock = feeder.create_publisher(Clock, "/clock", 100)
        leader = feeder.create_publisher(Odometry, "/leader/odom", 100)
        neighbour = feeder.create_publisher(LeaderEstimateMsg, "/f3/leader_estimate", 100)
        got: list[LeaderEstimateMsg] = []
        feeder.create_subscription(LeaderEstimateMsg, "/f1/leader_estimate", got.append, 100)
        matched(executor, [leader, neighbour], "observer")
        k = 0

        def ticks(seconds: float, until: Any = None, then: int = 0) -> None:
            """Ticks for ``seconds`` of wall time, or until ``until()`` (at most 20 s), then
            ``then`` ticks more (sim time, whatever the load)."""
            nonlocal k
            end = time.monotonic() + (20.0 if until else seconds)
            more = None
            while more is None or more > 0:
                if more is None and (until() if until else time.monotonic() >= end):
                    more = then
                elif more is not None:
                    more -= 1
                assert time.monotonic() < end + 30, "the guard never saw the change"
                t = k * 0.02
                t_ns = int(round(t * 1e9))
                leader.publish(convert.odometry(t_ns, (t, 0.0, 0.0), 1.0, 0.0, "world", "leader"))
                wrong = from_leader_state(t, (t, 0.6, 0.0), 1.0, 0.0)  # f3: 0.6 m to the left
                neighbour.publish(convert.leader_estimate_msg(wrong, "world"))
                for _ in range(4):
                    executor.spin_once(timeout_sec=0.002)
                clock.publish(Clock(clock=convert.to_stamp(t_ns + 20_000_000)))
                for _ in range(4):
                    executor.spin_once(timeout_sec=0.005)
                k += 1

        ticks(1.5)  # the guard has seen f3's writer alone: the owner
        pulled = got[-1].y
        assert pulled > 0.01  # f3 is summed (weight 1 against the leader's 10)
        intruder = rclpy.create_node("intruder", context=observer.context)
        intruder.create_publisher(LeaderEstimateMsg, "/f3/leader_estimate", 10)
        # polled every 0.5 s of steady time; then 3 s: f3 out, y back to the leader's
        ticks(0.0, lambda: observer._guard.intruded("/f3/leader_estimate"), 150)
        assert abs(got[-1].y) < 0.2 * pulled  # exp(-3) of it with f3 out; all of it if summed
        intruder.destroy_node()
        ticks(0.0, lambda: not observer._guard.intruded("/f3/leader_estimate"), 150)
        assert got[-1].y > 0.5 * pulled  # back in the sums
