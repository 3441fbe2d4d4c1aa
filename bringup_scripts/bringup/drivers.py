"""The driver contract, enforced: what bringup checks of a robot with ``driver: external``.

docs/drivers.md states the contract for people; this module checks it on the live graph, so a
driver that breaks it gets one line naming the robot, the topic and the fix instead of a swarm
that silently does not move. Checked while the swarm comes up (bounded by the robot's
``driver_timeout_s``):

- a publisher of the robot's odometry topic, of type nav_msgs/msg/Odometry, offering RELIABLE
  (the controllers and the recorder subscribe reliably; a best-effort publisher never matches);
- a subscriber (other than the recorder) of its command topic, of the type the topology names
  (``cmd_vel_type``: Twist or TwistStamped; Jazzy's diff_drive_controller takes TwistStamped);

and once the clock runs:

- a first odometry message within ``driver_timeout_s`` (wall time), then messages at least at
  ``MIN_RATE_FRACTION`` of the swarm's rate (a warning, once, if slower);
- stamps on the swarm's clock: an odometry stamped more than ``CLOCK_MISMATCH_S`` away from it (a
  driver on system time in a swarm on /clock, or the reverse) is an error naming both clocks,
  also before the clock starts (the controllers would drop every such message);
- every odometry message: finite pose and twist, ``header.frame_id`` the world frame (warning).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from formation_core.topology import Driver, Topology
from swarm_ros import params, topics

MIN_RATE_FRACTION = 0.8  # an external odometry slower than this fraction of rate_hz is reported
RATE_WINDOW_S = 2.0  # judged over windows of this wall time, from the first message on
WORLD_FRAME = params.node_defaults(params.SIM_ROBOT)["world_frame"]
CLOCK_MISMATCH_S = 10.0  # an odometry stamped this far from the swarm's clock is on another one
SYSTEM_TIME_SPAN_S = 86400.0  # a stamp within a day of the wall clock is read as system time


class DriverError(RuntimeError):
    """An external driver that breaks the contract; the message is one line."""


@dataclass
class _Watch:
    robot: str
    odom: str
    cmd_vel: str
    cmd_type: str
    timeout_s: float
    first_s: float | None = None
    count: int = 0
    window_start_s: float = 0.0
    window_count: int = 0
    warned: set[str] = field(default_factory=set)
    other_clock: str | None = None  # what an odometry on another clock said (an error)


class ExternalDrivers:
    """The external-driver robots a bringup hosts the controllers of, and their checks."""

    def __init__(self, topology: Topology, robots: set[str] | None, rate_hz: float,
                 say: Callable[[str], None], system_time: bool = False) -> None:
        self.rate_hz = rate_hz
        self.system_time = system_time  # the swarm's clock: system time, or /clock
        self._say = say
        self.watches = {
            r.topic(topics.ODOM): _Watch(r.name, r.topic(topics.ODOM), r.topic(topics.CMD_VEL),
                                         topics.cmd_vel_type(r.cmd_vel_stamped), r.driver_timeout_s)
            for r in topology.robots
            if r.driver is Driver.EXTERNAL and (robots is None or r.name in robots)
        }
        self._clock_started_s: float | None = None

    @property
    def odometry_topics(self) -> set[str]:
        return set(self.watches)

    # -- while the swarm comes up ------------------------------------------------------------

    def pending(self, node: Any, since_s: float, now_s: float | None = None) -> list[str]:
        """Robots whose driver is not up yet (none: all are). Raises :class:`DriverError` for a
        driver that is up but wrong, or one that did not come up within its time-out."""
        now_s = time.monotonic() if now_s is None else now_s
        waiting = []
        self._raise_other_clock()
        for w in self.watches.values():
            problem = self._graph_problem(node, w)
            if problem is None:
                continue
            if problem.startswith("!") or now_s - since_s > w.timeout_s:
                raise DriverError(f"robot {w.robot} (driver: external): {problem.lstrip('!')}"
                                  + ("" if problem.startswith("!") else
                                     f" within {w.timeout_s:g} s (driver_timeout_s)"))
            waiting.append(w.robot)
        return waiting

    def _graph_problem(self, node: Any, w: _Watch) -> str | None:
        pubs = node.get_publishers_info_by_topic(w.odom)
        if not pubs:
            return (f"no publisher of {w.odom} ({topics.ODOM_TYPE}): start its driver, or point "
                    f"topics.odom of the topology at the driver's odometry")
        problem = odometry_publisher_problem(pubs, w.odom)
        if problem is not None:
            return "!" + problem
        subs = [i for i in node.get_subscriptions_info_by_topic(w.cmd_vel)
                if i.node_name != node.get_name()]
        if not subs:
            return (f"nothing subscribes {w.cmd_vel}: start its driver, or point topics.cmd_vel of "
                    f"the topology at the driver's command input")
        problem = command_subscriber_problem(subs, w.cmd_vel, w.cmd_type)
        return None if problem is None else "!" + problem

    # -- once the clock runs ---------------------------------------------------------------------

    def clock_started(self, now_s: float | None = None) -> None:
        self._clock_started_s = time.monotonic() if now_s is None else now_s

    def heard(self, topic: str, msg: Any, clock_ns: int | None = None,
              now_s: float | None = None) -> None:
        """Note one odometry message of an external driver (decoded), heard when the swarm's
        clock read ``clock_ns`` (None: its stamp is not checked)."""
        w = self.watches.get(topic)
        if w is None:
            return
        now_s = time.monotonic() if now_s is None else now_s
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if w.other_clock is None and clock_ns is not None and \
                abs(stamp_ns - clock_ns) > CLOCK_MISMATCH_S * 1e9:
            w.other_clock = self._other_clock(w, stamp_ns, clock_ns)
        if w.first_s is None:
            w.first_s = w.window_start_s = now_s
        w.count += 1
        w.window_count += 1
        for key, problem in odometry_message_problems(msg, w.odom).items():
            self._warn_once(w, key, f"robot {w.robot}: {problem}")

    def check_running(self, now_s: float | None = None) -> None:
        """Raise :class:`DriverError` for a driver that never sent odometry; warn (once) for one
        that sends it too slowly."""
        self._raise_other_clock()
        if self._clock_started_s is None:
            return
        now_s = time.monotonic() if now_s is None else now_s
        for w in self.watches.values():
            if w.first_s is None:
                if now_s - self._clock_started_s > w.timeout_s:
                    raise DriverError(
                        f"robot {w.robot} (driver: external): {w.odom} has a publisher but not "
                        f"one message came in {w.timeout_s:g} s after the clock started"
                        + (" (the swarm is on system time and publishes no /clock: a driver "
                           "with use_sim_time:=true waits for one for ever; run it with "
                           "use_sim_time:=false)" if self.system_time else
                           " (a driver on use_sim_time publishes once it hears /clock: does it, "
                           "on this ROS_DOMAIN_ID? a driver stepped by its commands must publish "
                           "its pose once before the first command)"))
                continue
            span = now_s - w.window_start_s
            if span >= RATE_WINDOW_S:
                rate = w.window_count / span
                if rate < MIN_RATE_FRACTION * self.rate_hz:
                    self._warn_once(w, "rate", f"robot {w.robot}: {w.odom} arrives at {rate:.1f} Hz "
                                               f"(wall), below {MIN_RATE_FRACTION:.0%} of the swarm's "
                                               f"{self.rate_hz:g} Hz")
                w.window_start_s, w.window_count = now_s, 0

    def _raise_other_clock(self) -> None:
        for w in self.watches.values():
            if w.other_clock is not None:
                raise DriverError(w.other_clock)

    def _other_clock(self, w: _Watch, stamp_ns: int, clock_ns: int) -> str:
        """The one line for a driver whose odometry is stamped on another clock than the swarm's."""
        stamp_s, clock_s = stamp_ns / 1e9, clock_ns / 1e9
        if abs(stamp_s - time.time()) < SYSTEM_TIME_SPAN_S:
            theirs = "system time (the wall clock)"
        elif stamp_s < time.time() - SYSTEM_TIME_SPAN_S:
            theirs = "a simulated clock"
        else:
            theirs = "a clock of its own"
        ours = (f"system time (now {clock_s:.3f} s)" if self.system_time else
                f"simulated time from /clock (now {clock_s:.3f} s)")
        fix = ("run the driver with use_sim_time:=false, stamping system time"
               if self.system_time else
               "run the driver with use_sim_time:=true, or the swarm on system time "
               "(swarm run --system-time)")
        return (f"robot {w.robot} (driver: external): {w.odom} is stamped {stamp_s:.3f} s, on "
                f"{theirs}, but the swarm runs on {ours}: its controllers drop every such "
                f"message; {fix}")

    def _warn_once(self, w: _Watch, key: str, text: str) -> None:
        if key not in w.warned:
            w.warned.add(key)
            self._say(f"swarm: warning: {text}")


# -- the checks themselves, on what the graph and a message show (also swarm driver-check's) ----


def odometry_publisher_problem(publishers: list[Any], topic: str) -> str | None:
    """What breaks the contract in the publishers of an odometry ``topic`` (rclpy's
    ``TopicEndpointInfo`` list, non-empty), in one line; None if nothing does."""
    return odometry_type_problem(publishers, topic) or odometry_qos_problem(publishers, topic)


def odometry_type_problem(publishers: list[Any], topic: str) -> str | None:
    for info in publishers:
        if info.topic_type != topics.ODOM_TYPE:
            return f"{topic} is published as {info.topic_type}, the contract needs {topics.ODOM_TYPE}"
    return None


def odometry_qos_problem(publishers: list[Any], topic: str) -> str | None:
    from rclpy.qos import ReliabilityPolicy

    for info in publishers:
        if info.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
            who = "a node" if info.node_name.startswith("_NODE_NAME_UNKNOWN") else info.node_name
            return (f"{topic} is published best effort by {who}: the contract needs "
                    f"RELIABLE odometry (the controllers and the recorder subscribe reliably)")
    return None


def command_subscriber_problem(subscribers: list[Any], topic: str, cmd_type: str) -> str | None:
    """What breaks the contract in the subscribers of a command ``topic`` that the swarm sends
    as ``cmd_type``, in one line; None if nothing does."""
    for info in subscribers:
        if info.topic_type != cmd_type:
            other = "twist_stamped" if info.topic_type.endswith("TwistStamped") else "twist"
            return (f"its driver subscribes {topic} as {info.topic_type} but the topology "
                    f"sends {cmd_type}: set cmd_vel_type: {other}")
    return None


def odometry_message_problems(msg: Any, topic: str) -> dict[str, str]:
    """What breaks the contract in one odometry message (decoded) of ``topic``: ``finite`` and
    ``frame`` -> one line each; empty if nothing does."""
    problems = {}
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    values = (p.x, p.y, q.z, q.w, tw.linear.x, tw.angular.z)
    if not all(math.isfinite(v) for v in values):
        problems["finite"] = f"non-finite odometry on {topic} (the controllers stop the robot on it)"
    if msg.header.frame_id != WORLD_FRAME:
        problems["frame"] = (f"{topic} has frame_id {msg.header.frame_id!r}, the swarm's world "
                             f"frame is {WORLD_FRAME!r}: poses of different robots must share it")
    return problems
