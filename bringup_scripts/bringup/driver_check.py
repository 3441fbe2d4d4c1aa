"""``swarm driver-check``: a live driver judged against the contract of docs/drivers.md.

The probe runs beside the driver (the driver alone in its ROS domain: the probe owns ``/clock``,
paced at real time from t = 0 as a swarm's is), listens, commands a little, and judges, in at most
:data:`BUDGET_S`:

1. the graph (up to :data:`DISCOVERY_S`): the odometry publisher's type and QoS, the command
   subscriber's type and QoS, with bringup's own checks (``bringup.drivers``);
2. the odometry stream, the robot standing (:data:`STREAM_S`, a zero command each period as a
   swarm's controllers send, for a driver stepped by its commands): rate and jitter of its stamps,
   which clock the stamps are on, frame ids and finite numbers, and the robot's TF if it
   publishes any;
3. the watchdog: a small turn in place (:data:`WATCHDOG_OMEGA` for :data:`COMMAND_S`), then no
   commands: the robot must stop by itself;
4. with ``move``, a short straight run (:data:`MOVE_V` for :data:`MOVE_S`): the pose must move,
   and not exactly as commanded (encoder odometry, which cannot see slip).

Several robots are probed at once, on one clock. The judging functions (``judge_*``) are pure:
they take what the probe recorded, so they are tested without DDS.
"""
from __future__ import annotations

import math
import signal
import statistics
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

from bringup_scripts.bringup import drivers
from swarm_ros import topics

BUDGET_S = 15.0  # the whole check, wall time
DISCOVERY_S = 5.0  # for the driver's endpoints to show in the graph
STREAM_S = 2.0  # odometry recorded with the robot standing
COMMAND_S = 0.8  # the watchdog's turn in place ...
WATCHDOG_OMEGA = 0.25  # ... at this rate [rad/s] (about 11 degrees)
WATCHDOG_S = 0.5  # the contract's watchdog (docs/drivers.md) ...
STOP_WITHIN_S = 0.8  # ... and how soon after the last command the robot must be still here
AFTER_STOP_S = 1.2  # recorded after the last command
MOVE_V = 0.1  # --move: straight at this speed [m/s] ...
MOVE_S = 1.5  # ... for this long
SETTLE_S = 0.4  # recorded after the motion's stop command
CLOCK_TOLERANCE_S = 0.5  # a stamp this close to a clock is on it
SYSTEM_TOLERANCE_S = 2.0
# stamp intervals may stray this fraction of the period (95th percentile: a tick missed now and
# then, which the rate check allows, is one period), and never be longer than this many periods
JITTER_FRACTION = 1.0
MAX_GAP_PERIODS = 5.0
STILL_V, STILL_OMEGA = 0.005, 0.02  # below these [m/s, rad/s] the robot stands
EXACT_BAND = 0.005  # a reported speed this close to the commanded one is the command itself
POSE_TWIST_BAND = 0.1  # the pose's displacement and the twist's integral agree within this
TF_TOLERANCE_M, TF_TOLERANCE_RAD = 0.01, 0.01

CHECKS = ("odometry", "odometry_qos", "commands", "command_qos", "rate", "jitter", "clock",
          "frames", "tf", "watchdog", "motion")


class DriverCheckError(ValueError):
    """Bad input to the check (a topic name, a robot); one line."""


@dataclass(frozen=True)
class DriverTarget:
    """One driver to check: its robot, topics, command type and the swarm's rate."""

    robot: str
    odom: str
    cmd_vel: str
    cmd_type: str
    rate_hz: float


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool | None  # None: skipped (the reason in ``detail``)
    detail: str

    @property
    def word(self) -> str:
        return {True: "pass", False: "FAIL", None: "skip"}[self.ok]


class Checked(NamedTuple):
    """What :func:`check_drivers` found: robot -> its checks, and the wall time it took [s]."""

    results: dict[str, list[Check]]
    elapsed_s: float


@dataclass(frozen=True)
class Sample:
    """One odometry message as it arrived: wall (monotonic) and both clocks at arrival [s]."""

    wall_s: float
    clock_s: float | None  # the probe's /clock at arrival (None: no /clock, system time)
    system_s: float
    stamp_s: float
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    yaw: float
    v: float
    omega: float
    problems: tuple[tuple[str, str], ...] = ()  # bringup's message checks: (key, line)

    @property
    def swarm_s(self) -> float:
        """The swarm's time at arrival: the probe's /clock, else the system clock."""
        return self.system_s if self.clock_s is None else self.clock_s


@dataclass(frozen=True)
class Transform:
    parent: str
    child: str
    x: float
    y: float
    yaw: float


@dataclass
class Recording:
    """What the probe saw of one driver."""

    target: DriverTarget
    publishers: list[Any] = field(default_factory=list)  # TopicEndpointInfo of the odometry
    subscribers: list[Any] = field(default_factory=list)  # ... of the command topic
    samples: list[Sample] = field(default_factory=list)
    # /tf as it stood at the end of the standing recording: child frame -> its latest transform
    standing_transforms: dict[str, Transform] = field(default_factory=dict)
    other_clocks: list[str] = field(default_factory=list)  # other nodes publishing /clock
    clock: str = "sim"  # sim: the probe's /clock; system: no /clock
    stream: tuple[float, float] = (0.0, 0.0)  # wall span of the standing recording
    cut_short: str = ""  # why the commanded phases did not last their time (the budget ran out)
    # on the swarm's clock (Sample.swarm_s): the turn's first and last command; the run's
    # start, its stop command, and how long it was commanded [s]
    turn: tuple[float, float] | None = None
    move: tuple[float, float, float] | None = None
    commandable: bool = False


def yaw_of(qz: float, qw: float, qx: float = 0.0, qy: float = 0.0) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


# -- judging (pure) ------------------------------------------------------------------------------


def judge_graph(rec: Recording) -> list[Check]:
    """Topic names, types and QoS of both endpoints, by bringup's checks (bringup.drivers)."""
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    t = rec.target
    out = []
    state = _as_in_graph()
    pubs, subs = rec.publishers, rec.subscribers
    if not pubs:
        out.append(Check("odometry", False, f"no publisher of {t.odom} in {DISCOVERY_S:g} s: is "
                                            "the driver running, in this ROS_DOMAIN_ID, on this topic?"))
        out.append(Check("odometry_qos", None, "no publisher"))
    else:
        who = ", ".join(sorted({_node(i) for i in pubs}))
        problem = drivers.odometry_type_problem(pubs, t.odom)
        out.append(Check("odometry", problem is None,
                         problem or f"{t.odom}: {topics.ODOM_TYPE}, published by {who}"))
        problem = drivers.odometry_qos_problem(pubs, t.odom)
        if problem is None:
            for info in pubs:
                level, why = qos_check_compatible(info.qos_profile, state)
                if level == QoSCompatibility.ERROR:
                    problem = f"{t.odom} from {_node(info)} cannot match the swarm's subscribers: {why}"
        out.append(Check("odometry_qos", problem is None,
                         problem or f"{_qos(pubs[0].qos_profile)}: matches the swarm's subscribers"))
    if not subs:
        out.append(Check("commands", False, f"nothing subscribes {t.cmd_vel} in {DISCOVERY_S:g} s: "
                                            "is this the driver's command input?"))
        out.append(Check("command_qos", None, "no subscriber"))
    else:
        who = ", ".join(sorted({_node(i) for i in subs}))
        problem = drivers.command_subscriber_problem(subs, t.cmd_vel, t.cmd_type)
        out.append(Check("commands", problem is None,
                         problem or f"{t.cmd_vel}: {t.cmd_type}, subscribed by {who}"))
        problem = None
        for info in subs:
            level, why = qos_check_compatible(state, info.qos_profile)
            if level == QoSCompatibility.ERROR:
                problem = f"{t.cmd_vel} of {_node(info)} cannot match the swarm's publishers: {why}"
        out.append(Check("command_qos", problem is None,
                         problem or f"{_qos(subs[0].qos_profile)}: matches the swarm's publishers"))
    return out


def _as_in_graph() -> Any:
    """The swarm's state profile as the graph reports endpoints: durations left at their
    default (0) are infinite there, and the compatibility check must not take 0 for a deadline."""
    from rclpy.duration import Infinite
    from rclpy.qos import QoSProfile

    from swarm_ros.qos import STATE

    fields = {name: getattr(STATE, name) for name in (
        "history", "depth", "reliability", "durability", "liveliness")}
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        value = getattr(STATE, name)
        fields[name] = Infinite if value.nanoseconds == 0 else value
    return QoSProfile(**fields)


def _node(info: Any) -> str:
    if info.node_name.startswith("_NODE_NAME_UNKNOWN"):  # its node's name not discovered yet
        return "a node"
    namespace = info.node_namespace.rstrip("/")
    return f"{namespace}/{info.node_name}"


def _qos(profile: Any) -> str:
    return f"{profile.reliability.name}, {profile.durability.name}"


def _standing(rec: Recording) -> list[Sample]:
    start, end = rec.stream
    return [s for s in rec.samples if start <= s.wall_s <= end]


def judge_stream(rec: Recording) -> list[Check]:
    """Rate, jitter, clock and frames of the odometry recorded while the robot stood."""
    t = rec.target
    samples = _standing(rec)
    if not samples:
        if not rec.publishers:
            return [Check(name, None, "no odometry") for name in ("rate", "jitter", "clock", "frames")]
        if drivers.odometry_type_problem(rec.publishers, t.odom):
            why, ok = "no odometry of the contract's type", None
        elif drivers.odometry_qos_problem(rec.publishers, t.odom):
            why, ok = "no odometry received: its QoS does not match (odometry_qos)", None
        else:
            why, ok = f"no odometry message in {STREAM_S:g} s", False
            why += (" (a driver on /clock publishes once it hears /clock: use_sim_time:=true? "
                    "one that saw a later /clock, of an earlier check or run, may wait until this "
                    "one passes it: restart it)" if rec.clock == "sim" else
                    " (with --clock system no /clock runs: a driver on use_sim_time waits for one)")
        return [Check("rate", ok, why)] + [
            Check(name, None, "no odometry") for name in ("jitter", "clock", "frames")]
    return [judge_rate(samples, t.rate_hz), judge_jitter(samples, t.rate_hz),
            judge_clock(samples, rec.clock, rec.other_clocks), judge_frames(samples, t)]


def _stamps(samples: Sequence[Sample]) -> list[float]:
    return sorted(s.stamp_s for s in samples)


def judge_rate(samples: Sequence[Sample], rate_hz: float) -> Check:
    stamps = _stamps(samples)
    span = stamps[-1] - stamps[0]
    if len(stamps) < 3 or span <= 0.0:
        return Check("rate", False, f"{len(stamps)} messages spanning {span:.3f} s of stamps: too "
                                    f"few to have a rate (the swarm runs at {rate_hz:g} Hz)")
    rate = (len(stamps) - 1) / span
    ok = rate >= drivers.MIN_RATE_FRACTION * rate_hz
    return Check("rate", ok, f"{rate:.1f} Hz by its stamps ({len(stamps)} messages), the swarm "
                             f"needs at least {drivers.MIN_RATE_FRACTION * rate_hz:g} Hz "
                             f"({drivers.MIN_RATE_FRACTION:.0%} of {rate_hz:g} Hz)")


def _p95(values: Sequence[float]) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(math.ceil(0.95 * len(ordered))) - 1)]


def judge_jitter(samples: Sequence[Sample], rate_hz: float) -> Check:
    stamps = _stamps(samples)
    if len(stamps) < 3:
        return Check("jitter", None, "too few messages")
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    typical = statistics.median(gaps)
    stray = _p95([abs(g - typical) for g in gaps])
    arrivals = sorted(s.wall_s for s in samples)
    wall_gaps = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    wall_stray = _p95([abs(g - statistics.median(wall_gaps)) for g in wall_gaps])
    period = max(1.0 / rate_hz, typical)  # a driver's own slower rate is judged by the rate check
    allowed, longest = JITTER_FRACTION * period, MAX_GAP_PERIODS * period
    ok = stray <= allowed + 1e-6 and max(gaps) <= longest + 1e-6
    return Check("jitter", ok, f"stamp intervals {typical * 1e3:.1f} ms, 95 % within "
                               f"{stray * 1e3:.1f} ms, longest {max(gaps) * 1e3:.1f} ms (allowed: "
                               f"{allowed * 1e3:.0f} ms, {longest * 1e3:.0f} ms); "
                               f"arrivals 95 % within {wall_stray * 1e3:.1f} ms")


def judge_clock(samples: Sequence[Sample], clock: str, other_clocks: Sequence[str] = ()) -> Check:
    """Which clock the stamps are on: the probe's /clock (``clock="sim"``), the system clock
    (``"system"``: no /clock runs), or neither."""
    last = samples[-1].stamp_s
    to_system = statistics.median(s.stamp_s - s.system_s for s in samples)
    on_system = abs(to_system) <= SYSTEM_TOLERANCE_S
    if clock == "system":
        if on_system:
            return Check("clock", True, f"stamps on the system clock ({to_system * 1e3:+.0f} ms "
                                        "from it at arrival)")
        return Check("clock", False, f"stamps at {last:.3f} s are not system time "
                                     f"({to_system:+.1f} s from it): with --clock system the driver "
                                     "must stamp with the system clock (use_sim_time:=false)")
    if other_clocks:
        return Check("clock", False, f"another node publishes /clock ({', '.join(other_clocks)}): "
                                     "run driver-check with the driver alone in its ROS_DOMAIN_ID")
    to_clock = statistics.median(s.stamp_s - s.clock_s for s in samples if s.clock_s is not None)
    if abs(to_clock) <= CLOCK_TOLERANCE_S:
        return Check("clock", True, f"stamps on the swarm's /clock ({to_clock * 1e3:+.0f} ms from "
                                    "it at arrival)")
    if on_system:
        return Check("clock", False, f"stamps on the system clock ({last:.1f} s), not on the "
                                     f"swarm's /clock ({to_clock:+.1f} s from it): run the driver "
                                     "with use_sim_time:=true (or check a system-time driver with "
                                     "--clock system)")
    return Check("clock", False, f"stamps at {last:.3f} s are on neither the swarm's /clock "
                                 f"({to_clock:+.3f} s from it) nor the system clock: stamp with the "
                                 "node's clock (get_clock().now()) and run with use_sim_time:=true")


def judge_frames(samples: Sequence[Sample], target: DriverTarget) -> Check:
    problems = dict(p for s in samples for p in s.problems)
    children = sorted({s.child_frame_id for s in samples})
    frames = sorted({s.frame_id for s in samples})
    if not problems.get("frame") and any(not c or c in frames for c in children):
        problems["child"] = (f"{target.odom} has child_frame_id {children[0]!r}: name the "
                             "robot's base frame (e.g. <robot>/base_link)")
    if problems:
        return Check("frames", False, "; ".join(problems[k] for k in sorted(problems)))
    return Check("frames", True, f"{frames[0]} -> {', '.join(children)}, every number finite")


def judge_tf(rec: Recording) -> Check:
    """Whether the driver publishes TF, and if its chain from world reaches the odometry's
    child frame, whether that pose agrees with the odometry's (the robot standing)."""
    samples = _standing(rec)
    if not samples:
        return Check("tf", None, "no odometry to compare TF with")
    last = samples[-1]
    chain = []
    frame = last.child_frame_id
    tf = rec.standing_transforms
    while frame in tf and len(chain) < 10:
        chain.append(tf[frame])
        frame = tf[frame].parent
    if not chain:
        return Check("tf", True, f"no TF of {last.child_frame_id} on {topics.TF} (optional: the "
                                 "controllers read no TF; Foxglove shows it if there is)")
    names = " -> ".join([chain[-1].parent, *(c.child for c in reversed(chain))])
    if frame != last.frame_id:
        return Check("tf", True, f"{names} (not connected to {last.frame_id}: the swarm reads no TF)")
    x = y = yaw = 0.0
    for c in reversed(chain):  # world first
        x, y = x + math.cos(yaw) * c.x - math.sin(yaw) * c.y, y + math.sin(yaw) * c.x + math.cos(yaw) * c.y
        yaw += c.yaw
    off, turn = math.hypot(x - last.x, y - last.y), abs(_wrap(yaw - last.yaw))
    if off > TF_TOLERANCE_M or turn > TF_TOLERANCE_RAD:
        return Check("tf", False, f"{names} puts the robot {off:.3f} m, {turn:.3f} rad from its "
                                  f"odometry's pose: publish TF from the same pose source")
    return Check("tf", True, f"{names}, agreeing with the odometry (within {off * 1e3:.1f} mm)")


def _moving(a: Sample, b: Sample) -> bool:
    """Whether the robot moved between two consecutive samples (by its twist or its pose)."""
    dt = b.stamp_s - a.stamp_s
    by_pose = dt > 0 and (math.hypot(b.x - a.x, b.y - a.y) / dt > STILL_V
                          or abs(_wrap(b.yaw - a.yaw)) / dt > STILL_OMEGA)
    return by_pose or abs(b.v) > STILL_V or abs(b.omega) > STILL_OMEGA


def judge_watchdog(rec: Recording) -> Check:
    if rec.turn is None:
        return Check("watchdog", None, "not commanded (--no-motion)" if rec.commandable else
                     "no command input of the swarm's type to command")
    first, last = rec.turn
    during = [s for s in rec.samples if first + 0.3 <= s.swarm_s <= last]
    end = min(last + AFTER_STOP_S, rec.move[0] if rec.move else math.inf)  # not the run's start
    after = [s for s in rec.samples if last <= s.swarm_s < end]
    if len(during) < 2 or len(after) < 2:
        return Check("watchdog", None, rec.cut_short or "no odometry of the contract's type to "
                                                         "judge it by")
    if not any(_moving(a, b) for a, b in zip(during, during[1:], strict=False)):
        return Check("watchdog", False, f"the robot did not turn when commanded (omega "
                                        f"{WATCHDOG_OMEGA:g} rad/s for {COMMAND_S:g} s): does the "
                                        "driver apply its commands?")
    moving_until = last
    for a, b in zip(after, after[1:], strict=False):
        if _moving(a, b):
            moving_until = b.swarm_s
    if after[-1].swarm_s - last < STOP_WITHIN_S + 0.2:
        return Check("watchdog", None, rec.cut_short or "recorded too briefly after the commands "
                                                         "stopped")
    stopped = moving_until - last
    if stopped > STOP_WITHIN_S:
        return Check("watchdog", False, f"still moving {stopped:.2f} s after the last command "
                                        f"(omega {after[-1].omega:.3f} rad/s): stop the robot "
                                        f"when commands stop ({WATCHDOG_S:g} s, as sim_robot and "
                                        "diff_drive_controller's cmd_vel_timeout do)")
    return Check("watchdog", True, f"stopped by itself {stopped:.2f} s after the last command "
                                   f"(contract: {WATCHDOG_S:g} s)")


def judge_motion(rec: Recording, slip_free: bool = False) -> Check:
    """--move: a straight run of ``MOVE_V`` for ``move[2]`` s of the swarm's clock."""
    if rec.move is None:
        return Check("motion", None, (
            "no command input of the swarm's type to command" if not rec.commandable else
            rec.cut_short or f"not asked (--move drives the robot {MOVE_V * MOVE_S * 100:.0f} cm "
                             "straight ahead)"))
    start, stop, commanded_s = rec.move
    before = [s for s in rec.samples if s.swarm_s <= start]
    moving = [s for s in rec.samples if start < s.swarm_s <= stop]
    after = [s for s in rec.samples if s.swarm_s > stop + SETTLE_S * 0.6]
    missing = [what for what, got in (("before", before), ("during", moving), ("after", after))
               if not got]
    if missing:
        return Check("motion", None, rec.cut_short or (
            "no odometry of the contract's type to judge it by" if len(missing) == 3 else
            f"no odometry {' or '.join(missing)} the run"))
    p0, p1 = before[-1], after[-1]
    commanded = MOVE_V * commanded_s
    moved = math.hypot(p1.x - p0.x, p1.y - p0.y)
    window = [s for s in rec.samples if p0.stamp_s <= s.stamp_s <= p1.stamp_s]
    by_twist = sum(abs(b.v) * (b.stamp_s - a.stamp_s) for a, b in zip(window, window[1:], strict=False))
    steady = [s.v for s in moving if s.swarm_s >= start + 0.4 * (stop - start)]
    speed = statistics.median(steady) if steady else 0.0
    said = f"pose moved {moved:.3f} m for {commanded:.3f} m commanded"
    if moved < 0.2 * commanded:
        if by_twist > 0.5 * commanded:
            return Check("motion", False, f"twist-only odometry: its twist says the robot went "
                                          f"{by_twist:.3f} m but its {said}: the laws need the pose "
                                          "(docs/drivers.md section 2)")
        return Check("motion", False, f"the robot did not move: {said}")
    ratio = moved / commanded
    if by_twist > 0.2 * commanded and abs(moved / by_twist - 1.0) > POSE_TWIST_BAND:
        return Check("motion", False, f"{said}, but its twist says {by_twist:.3f} m: pose and "
                                      "twist come from different sources (an encoder pose beside "
                                      "a real twist, or the reverse): both must be the real motion")
    if abs(speed / MOVE_V - 1.0) <= EXACT_BAND and abs(ratio - 1.0) <= 0.05 and not slip_free:
        return Check("motion", False, f"{said}, at exactly the commanded speed ({speed:.4f} m/s): "
                                      "encoder odometry, which cannot see slip (docs/drivers.md "
                                      "section 2); pass --slip-free if this robot truly does not slip")
    return Check("motion", True, f"{said} (ratio {ratio:.2f}, speed {speed:.3f} m/s): a pose "
                                 "source that sees the robot's real motion")


def judge(rec: Recording, slip_free: bool = False) -> list[Check]:
    """Every check of one driver, in :data:`CHECKS` order."""
    return [*judge_graph(rec), *judge_stream(rec), judge_tf(rec), judge_watchdog(rec),
            judge_motion(rec, slip_free)]


# -- the probe (rclpy) --------------------------------------------------------------------------


class _Probe:
    """One node that listens to every target's odometry and /tf, and commands each target."""

    def __init__(self, node: Any, targets: Sequence[DriverTarget], clock: Any) -> None:
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        from swarm_ros.qos import STATE

        self.node, self.clock = node, clock
        self.recordings = {t.robot: Recording(t, clock="sim" if clock is not None else "system")
                           for t in targets}
        self.commands: dict[str, tuple[float, float] | None] = {t.robot: None for t in targets}
        self.transforms: dict[str, Transform] = {}  # every /tf child frame -> its latest
        self.publishers = {}
        for t in targets:
            stamped = t.cmd_type == topics.cmd_vel_type(True)
            self.publishers[t.robot] = (node.create_publisher(
                TwistStamped if stamped else Twist, t.cmd_vel, STATE), stamped)
            node.create_subscription(Odometry, t.odom,
                                     lambda msg, robot=t.robot: self._on_odom(robot, msg), STATE)
        node.create_subscription(TFMessage, topics.TF, self._on_tf, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))  # hears reliable ones too
        node.create_timer(1.0 / max(t.rate_hz for t in targets), self._send)

    def now_s(self) -> float:
        """The swarm's time: the probe's /clock, or the system clock without one."""
        if self.clock is not None:
            return self.clock.now_ns * 1e-9
        return time.time()

    def _on_odom(self, robot: str, msg: Any) -> None:
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        rec = self.recordings[robot]
        sample = Sample(
            wall_s=time.monotonic(), clock_s=self.now_s() if self.clock is not None else None,
            system_s=time.time(), stamp_s=msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
            frame_id=msg.header.frame_id, child_frame_id=msg.child_frame_id, x=p.x, y=p.y,
            yaw=yaw_of(q.z, q.w, q.x, q.y), v=tw.linear.x, omega=tw.angular.z,
            problems=tuple(drivers.odometry_message_problems(msg, rec.target.odom).items()))
        rec.samples.append(sample)

    def _on_tf(self, msg: Any) -> None:
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            transform = Transform(t.header.frame_id, t.child_frame_id, tr.x, tr.y,
                                  yaw_of(q.z, q.w, q.x, q.y))
            self.transforms[t.child_frame_id] = transform

    def _send(self) -> None:
        from swarm_ros import convert

        for robot, command in self.commands.items():
            if command is not None:
                pub, stamped = self.publishers[robot]
                pub.publish(convert.twist(*command, stamped, int(self.now_s() * 1e9)))

    def graph(self) -> bool:
        """Read each target's endpoints from the graph; whether all are there."""
        complete = True
        own = self.node.get_name()
        for rec in self.recordings.values():
            rec.publishers = self.node.get_publishers_info_by_topic(rec.target.odom)
            rec.subscribers = [i for i in self.node.get_subscriptions_info_by_topic(
                rec.target.cmd_vel) if i.node_name != own]
            complete &= bool(rec.publishers) and bool(rec.subscribers)
        return complete


def check_drivers(targets: Sequence[DriverTarget], *, clock: str = "sim", move: bool = False,
                  motion: bool = True, slip_free: bool = False,
                  say: Callable[[str], None] | None = None) -> Checked:
    """Probe ``targets`` (each robot's driver, running) and judge them.

    ``clock``: ``sim`` publishes /clock (real-time pace, from 0) and expects stamps on it;
    ``system`` publishes none and expects system-time stamps. ``motion`` False sends no command
    (the watchdog is skipped); ``move`` adds the straight run. The commanded phases last their
    time on the swarm's clock (a loaded machine slows it), all of it within :data:`BUDGET_S`."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from swarm_ros import convert, dds

    say = say or (lambda line: None)
    began = time.monotonic()
    budget_end = began + BUDGET_S - 1.0  # the rest: judging and teardown
    dds.configure()  # loopback unless SWARM_DDS_PROFILE says otherwise; the environment's domain
    context = Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    nodes: list[Any] = []

    signalled: list[int] = []  # SIGINT or SIGTERM: end the phases, tear down, then say so

    def spin_until(done: Callable[[], bool], wall_deadline: float) -> None:
        while not done() and not signalled and time.monotonic() < min(wall_deadline, budget_end):
            executor.spin_once(timeout_sec=0.01)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, lambda number, _frame: signalled.append(number))
    try:
        node = rclpy.create_node("swarm_driver_check", context=context)
        nodes.append(node)
        sim_clock = None
        if clock == "sim":
            from sim_robot.clock import SimClock
            from swarm_ros.qos import DEFAULT as DEFAULT_QOS

            rate = max(t.rate_hz for t in targets)
            sim_clock = SimClock(convert.period_ns(rate), 1.0, qos=DEFAULT_QOS, context=context)
            nodes.append(sim_clock)
        probe = _Probe(node, targets, sim_clock)
        for n in nodes:
            executor.add_node(n)
        clock_began = time.monotonic()
        if sim_clock is not None:
            sim_clock.start()
        say(f"swarm: driver-check: waiting up to {DISCOVERY_S:g} s for "
            f"{', '.join(t.robot for t in targets)}")
        spin_until(probe.graph, time.monotonic() + DISCOVERY_S)
        now = time.monotonic()
        spin_until(lambda: False, now + 0.2)  # the match's other side (at the driver) settles
        clocks = node.get_publishers_info_by_topic(topics.CLOCK)  # ours, and any other
        others = [_node(i) for i in clocks] if sim_clock is not None and len(clocks) > 1 else []
        commandable = []
        for rec in probe.recordings.values():
            rec.other_clocks = others
            rec.commandable = bool(rec.subscribers) and drivers.command_subscriber_problem(
                rec.subscribers, rec.target.cmd_vel, rec.target.cmd_type) is None
            if rec.commandable:
                commandable.append(rec)

        def command(value: tuple[float, float] | None) -> float:
            for rec in commandable:
                probe.commands[rec.target.robot] = value
            return probe.now_s()

        def hold(until_s: float) -> None:  # on the swarm's clock
            spin_until(lambda: probe.now_s() >= until_s, budget_end)
            if probe.now_s() < until_s:
                pace = (f": the swarm's clock ran at {probe.now_s() / (time.monotonic() - clock_began):.0%} "
                        "of real time (a loaded machine?)" if sim_clock is not None else "")
                for rec in commandable:
                    rec.cut_short = rec.cut_short or f"cut short by the {BUDGET_S:g} s budget{pace}"

        if not any(rec.publishers for rec in probe.recordings.values()):
            motion = False  # no odometry anywhere: nothing to record or command
        if motion:  # standing as in a swarm: the controllers send a command each period
            command((0.0, 0.0))
        start = time.monotonic()
        spin_until(lambda: not any(rec.publishers for rec in probe.recordings.values()),
                   start + STREAM_S)
        for rec in probe.recordings.values():
            rec.stream = (start, time.monotonic())
            rec.standing_transforms = dict(probe.transforms)
        if motion and commandable:
            say(f"swarm: driver-check: turning {', '.join(r.target.robot for r in commandable)} "
                f"in place ({WATCHDOG_OMEGA:g} rad/s for {COMMAND_S:g} s), then no command")
            first = command((0.0, WATCHDOG_OMEGA))
            hold(first + COMMAND_S)
            last = command(None)
            for rec in commandable:
                rec.turn = (first, last)
            hold(last + AFTER_STOP_S)
            if move:
                say(f"swarm: driver-check: driving {MOVE_V * MOVE_S * 100:.0f} cm straight ahead")
                begun = command((MOVE_V, 0.0))
                hold(begun + MOVE_S)
                stopped = command((0.0, 0.0))  # a controller stopping it: zero commands
                for rec in commandable:
                    rec.move = (begun, stopped, stopped - begun)
                hold(stopped + SETTLE_S)
                command(None)
        results = {robot: judge(rec, slip_free) for robot, rec in probe.recordings.items()}
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    if signalled:
        raise KeyboardInterrupt
    return Checked(results, time.monotonic() - began)


def as_data(checked: Checked, targets: Sequence[DriverTarget]) -> dict[str, Any]:
    """``--json``: every robot's checks; ``ok`` when none failed; the time the check took."""
    robots = []
    for t in targets:
        checks = checked.results[t.robot]
        robots.append({**asdict(t), "ok": all(c.ok is not False for c in checks),
                       "checks": [asdict(c) for c in checks]})
    return {"ok": all(r["ok"] for r in robots), "elapsed_s": round(checked.elapsed_s, 3),
            "robots": robots}


def format_text(checked: Checked, targets: Sequence[DriverTarget]) -> str:
    lines = []
    width = max(len(n) for n in CHECKS)
    for t in targets:
        checks = checked.results[t.robot]
        lines.append(f"{t.robot}: odometry {t.odom}, commands {t.cmd_vel} ({t.cmd_type}), "
                     f"{t.rate_hz:g} Hz")
        lines += [f"  {c.word}  {c.name:<{width}}  {c.detail}" for c in checks]
        counts = [sum(c.ok is k for c in checks) for k in (True, False, None)]
        lines.append(f"{t.robot}: {counts[0]} pass, {counts[1]} fail, {counts[2]} skip")
    lines.append(f"driver-check: {checked.elapsed_s:.1f} s")
    return "\n".join(lines)
