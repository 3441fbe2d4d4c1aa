"""The swarm's health, per robot, from the topics its robots publish: what ``/diagnostics`` says.

Pure computation over raw CDR messages (no rclpy but the serialization in :func:`encode`): the
recorder feeds every message of the watched topics to :meth:`SwarmHealth.heard` and publishes
what it returns (bringup_scripts/bags/recorder.py, docs/diagnostics.md). Per robot, one
``DiagnosticStatus`` a second of simulated time, named ``swarm: robot <name>``:

- **driver rate**: odometry messages stamped in the last second against the ``/clock`` ticks of
  that second (the plants and drivers step once a tick); ERROR when the odometry is silent;
- **controller**: the ``slip_estimate`` every answer publishes; ERROR when silent;
- **slip-estimate convergence**: the estimate, its relative change over the last second, and
  whether that is under :data:`SETTLED_PER_S`;
- **slip identifier**: the estimate's 1-sigma and the share of the identifier's gain in use
  (``slip_uncertainty``), the pose source's noise and whether it was estimated or declared
  (``pose_noise``);
- **refused inputs**: once a robot's controller refused an odometry or its observer refused
  or gated a neighbour's estimate as implausible (issue 26), the counts so far
  (``refused_odometry``, ``refused_estimates``, ``gated_estimates``), WARN in a second in which
  one rose;
- **estimate age** (followers): how old the newest leader estimate is, and **safe mode**: a
  live controller whose estimate is missing, the observer's "no estimate" marker, or older than
  the follower's ``estimate_timeout_s`` holds its robot still (WARN).

Levels are those of ``diagnostic_msgs/DiagnosticStatus`` (STALE: nothing heard yet). A status's
message names what is wrong in words that do not change from second to second (the numbers are
its key-values), so that ``swarm report`` can tell one lasting warning from many.

Reproducible in lockstep: a second ``[T - 1 s, T)`` is judged from the messages *stamped* in it,
at the first message stamped ``T`` or later (its ``/clock`` tick or a robot's answer to it), by
which time the lockstep clock has heard every answer to the ticks before ``T``.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from swarm_ros import cdr, params, topics

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
ROBOT_STATUS = "swarm: robot"  # DiagnosticStatus.name: f"{ROBOT_STATUS} {robot}"
PERIOD_NS = cdr.NS_PER_S  # one status a robot per second of simulated time
SILENT_S = 0.5  # odometry or answers older than this: silent (the plants' command time-out)
SLOW_FRACTION = 0.9  # fewer odometry messages than this share of the clock's ticks: slow
SETTLED_PER_S = 0.005  # slip estimate changing less than 0.5 % a second: settled
# topics of a robot that are odometry but not its localization
_NOT_ODOMETRY = (topics.WHEEL_ODOM, topics.GROUND_TRUTH, topics.REFERENCE)


class Status(NamedTuple):
    """One ``diagnostic_msgs/DiagnosticStatus``, plain."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...]


class RobotTopics(NamedTuple):
    """What is watched of one robot: its odometry (None: not known), controller answers and,
    for a follower, its leader estimate."""

    odom: str | None
    slip: str
    estimate: str | None
    uncertainty: str | None = None  # the identifier's slip_uncertainty (None: not recorded)
    noise: str | None = None  # its pose_noise
    refused: tuple[str, ...] = ()  # its refused_odometry and refused_estimates


def robot_topics(recorded: Mapping[str, str]) -> dict[str, RobotTopics]:
    """The robots of a run from its topics (name -> type, as ``plan.recorded_topics`` gives
    them): every ``/<r>/slip_estimate`` is a robot, a ``/<r>/leader_estimate`` a follower; its
    odometry is ``/<r>/odom``, or the one other Odometry topic of ``/<r>/`` (an external
    driver's remapped odometry), or the one Odometry topic no robot claims."""
    suffix = "/" + topics.SLIP_ESTIMATE
    names = [t[1:-len(suffix)] for t in recorded if t.endswith(suffix) and t.count("/") == 2]
    odometry = [t for t, kind in recorded.items() if kind == topics.ODOM_TYPE
                and t.rsplit("/", 1)[-1] not in _NOT_ODOMETRY]
    out: dict[str, RobotTopics] = {}
    for name in names:
        own = [t for t in odometry if t.startswith(f"/{name}/")]
        default = topics.qualified(name, topics.ODOM)
        odom = default if default in own else own[0] if len(own) == 1 else None
        estimate = topics.qualified(name, topics.LEADER_ESTIMATE)
        uncertainty = topics.qualified(name, topics.SLIP_UNCERTAINTY)
        noise = topics.qualified(name, topics.POSE_NOISE)
        # published only once something is refused: watched whether or not recorded yet
        refused = (topics.qualified(name, topics.REFUSED_ODOMETRY),
                   topics.qualified(name, topics.REFUSED_ESTIMATES),
                   topics.qualified(name, topics.REFUSED_MAPS))
        out[name] = RobotTopics(odom, topics.qualified(name, topics.SLIP_ESTIMATE),
                                estimate if estimate in recorded else None,
                                uncertainty if uncertainty in recorded else None,
                                noise if noise in recorded else None, refused)
    claimed = {r.odom for r in out.values()}
    unclaimed = [t for t in odometry if t not in claimed
                 and not any(t.startswith(f"/{n}/") for n in out)]
    missing = [n for n, r in out.items() if r.odom is None]
    if len(missing) == 1 and len(unclaimed) == 1:
        out[missing[0]] = out[missing[0]]._replace(odom=unclaimed[0])
    return out


@dataclass
class _Robot:
    name: str
    follower: bool
    has_odom: bool
    odom_count: int = 0  # odometry messages stamped in the current second
    odom_ns: int | None = None  # the newest odometry stamp
    slip: bytes | None = None  # the newest slip_estimate (raw)
    slip_ns: int | None = None
    settled_from: tuple[float, float] | None = None  # the estimate at the last status
    estimate_ns: int | None = None  # the newest stamp of a true estimate
    marker: bool = False  # the newest leader_estimate says "no estimate"
    uncertainty: bytes | None = None  # the newest slip_uncertainty (raw)
    noise: bytes | None = None  # the newest pose_noise (raw)
    # inputs refused so far (refused_odometry x; refused_estimates x, y), and at the last status
    refused: dict[str, int] | None = None
    refused_before: dict[str, int] | None = None


_CLOCK, _ODOM, _SLIP, _ESTIMATE, _UNCERTAINTY, _NOISE, _REFUSED = range(7)


class SwarmHealth:
    """Per-robot health from the raw messages of the robots' topics (see the module doc)."""

    def __init__(self, robots: Mapping[str, RobotTopics],
                 estimate_timeout_s: float | None = None, period_ns: int = PERIOD_NS) -> None:
        if estimate_timeout_s is None:
            estimate_timeout_s = float(params.node_defaults(params.FOLLOWER)["estimate_timeout_s"])
        self._timeout_ns = int(round(estimate_timeout_s * cdr.NS_PER_S))
        self._period_ns = int(period_ns)
        self._due: int | None = None  # the end of the second being gathered (from the first
        #   message: a run on system time starts at no whole second of it)
        self._ticks = 0  # /clock ticks stamped in the current second
        self._clock_ns = -1  # the newest tick
        self._robots = [_Robot(name, r.estimate is not None, r.odom is not None)
                        for name, r in robots.items()]
        self.watched: dict[str, tuple[_Robot | None, int]] = {topics.CLOCK: (None, _CLOCK)}
        for robot, r in zip(self._robots, robots.values(), strict=True):
            if r.odom is not None:
                self.watched[r.odom] = (robot, _ODOM)
            self.watched[r.slip] = (robot, _SLIP)
            if r.estimate is not None:
                self.watched[r.estimate] = (robot, _ESTIMATE)
            if r.uncertainty is not None:
                self.watched[r.uncertainty] = (robot, _UNCERTAINTY)
            if r.noise is not None:
                self.watched[r.noise] = (robot, _NOISE)
            for t in r.refused:
                self.watched[t] = (robot, _REFUSED)

    @classmethod
    def of_topics(cls, recorded: Mapping[str, str]) -> SwarmHealth | None:
        """The health of the robots ``recorded`` names (:func:`robot_topics`); None: no robot."""
        robots = robot_topics(recorded)
        return cls(robots) if robots else None

    @property
    def robots(self) -> list[str]:
        return [r.name for r in self._robots]

    def heard(self, topic: str, data: bytes) -> tuple[int, list[Status]] | None:
        """Take one message of a watched topic. The first one stamped at or after the end of the
        current second closes it: returns (that end [ns], every robot's status), computed before
        this message counts."""
        entry = self.watched.get(topic)
        stamp = cdr.raw_stamp_ns(data) if entry is not None else None
        if entry is None or stamp is None:
            return None
        out = None
        if self._due is None:
            self._due = (stamp // self._period_ns + 1) * self._period_ns
        if stamp >= self._due:
            out = (self._due, self.close(self._due))
            self._due = (stamp // self._period_ns + 1) * self._period_ns
        robot, kind = entry
        if robot is None:
            if stamp >= self._clock_ns:  # a tick that goes back (refused by the nodes) is no tick
                self._ticks += 1
                self._clock_ns = stamp
        elif kind == _ODOM:
            robot.odom_count += 1
            robot.odom_ns = stamp if robot.odom_ns is None else max(robot.odom_ns, stamp)
        elif kind == _SLIP:
            if robot.slip_ns is None or stamp >= robot.slip_ns:
                robot.slip, robot.slip_ns = data, stamp
        elif kind == _UNCERTAINTY:
            robot.uncertainty = data
        elif kind == _NOISE:
            robot.noise = data
        elif kind == _REFUSED:
            _count_refused(robot, topic, data)
        else:
            try:
                estimate = cdr.decode_leader_estimate(data)
            except cdr.CdrError:  # unreadable: no estimate the follower could use
                estimate = None
            robot.marker = estimate is None
            if estimate is not None:
                robot.estimate_ns = stamp
        return out

    def close(self, now_ns: int) -> list[Status]:
        """Every robot's status at ``now_ns``, then start the next second."""
        out = [self._status(robot, now_ns) for robot in self._robots]
        self._ticks = 0
        for robot in self._robots:
            robot.odom_count = 0
        return out

    def _status(self, robot: _Robot, now_ns: int) -> Status:
        problems: list[tuple[int, str]] = []
        values: list[tuple[str, str]] = []
        period_s = self._period_ns / cdr.NS_PER_S
        if robot.has_odom:
            values += [("odom_rate_hz", _number(robot.odom_count / period_s)),
                       ("clock_rate_hz", _number(self._ticks / period_s)),
                       ("odom_age_s", _age(robot.odom_ns, now_ns))]
            if robot.odom_ns is None:
                problems.append((STALE, "no odometry yet"))
            elif now_ns - robot.odom_ns > SILENT_S * cdr.NS_PER_S:
                problems.append((ERROR, "odometry silent"))
            elif self._ticks >= 2 and robot.odom_count < SLOW_FRACTION * self._ticks:
                problems.append((WARN, "odometry slower than the clock"))
        answering = robot.slip_ns is not None and \
            now_ns - robot.slip_ns <= SILENT_S * cdr.NS_PER_S
        if robot.slip_ns is None:
            problems.append((STALE, "no controller answer yet"))
        elif not answering:
            problems.append((ERROR, "controller silent"))
        settled = self._slip_values(robot, values, period_s)
        _identifier_values(robot, values)
        if robot.follower:
            fresh = robot.estimate_ns is not None and not robot.marker and \
                now_ns - robot.estimate_ns <= self._timeout_ns
            values += [("estimate_age_s", _age(robot.estimate_ns, now_ns)),
                       ("safe_mode", "true" if answering and not fresh else "false")]
            if answering and not fresh:
                problems.append((WARN, "safe mode: no fresh leader estimate"))
        if robot.refused:  # only once something was refused: a clean run's statuses unchanged
            values += [(k, str(n)) for k, n in sorted(robot.refused.items())]
            if robot.refused != robot.refused_before:
                problems.append((WARN, "inputs refused as implausible"))
            robot.refused_before = dict(robot.refused)
        problems.sort(key=lambda p: -p[0])  # the worst first (a stable sort: in order of checks)
        level = problems[0][0] if problems else OK
        message = "; ".join(text for _, text in problems) if problems else (
            "slip estimate settled" if settled else "slip estimate converging")
        return Status(level, f"{ROBOT_STATUS} {robot.name}", message, robot.name, tuple(values))

    @staticmethod
    def _slip_values(robot: _Robot, values: list[tuple[str, str]], period_s: float) -> bool:
        """The slip estimate's key-values; whether it is settled."""
        if robot.slip is None:
            return False
        try:
            v = cdr.decode_vector3_stamped(robot.slip)
        except cdr.CdrError:
            return False
        now = (v.x, v.y)
        before, robot.settled_from = robot.settled_from, now
        change = None if before is None else max(
            abs(a - b) / max(abs(b), 1e-9) for a, b in zip(now, before, strict=True)) / period_s
        settled = change is not None and change < SETTLED_PER_S
        values += [("slip_left", _number(v.x)), ("slip_right", _number(v.y)),
                   ("slip_change_per_s", "none" if change is None else _number(change)),
                   ("slip_settled", "true" if settled else "false")]
        return settled


def _count_refused(robot: _Robot, topic: str, data: bytes) -> None:
    """Take a robot's newest count of refused inputs (``refused_odometry``: odometries its
    controller refused; ``refused_estimates``: samples its observer refused, and gated;
    ``refused_maps``: neighbours' slip maps its controller refused)."""
    try:
        v = cdr.decode_vector3_stamped(data)
    except cdr.CdrError:
        return
    counts = robot.refused if robot.refused is not None else {}
    if topic.endswith("/" + topics.REFUSED_ODOMETRY):
        counts["refused_odometry"] = max(counts.get("refused_odometry", 0), int(v.x))
    elif topic.endswith("/" + topics.REFUSED_MAPS):
        counts["refused_maps"] = max(counts.get("refused_maps", 0), int(v.x))
    else:
        counts["refused_estimates"] = max(counts.get("refused_estimates", 0), int(v.x))
        counts["gated_estimates"] = max(counts.get("gated_estimates", 0), int(v.y))
    robot.refused = counts


def _identifier_values(robot: _Robot, values: list[tuple[str, str]]) -> None:
    """The slip identifier's key-values: the estimate's 1-sigma, the share of its gain in use, and
    the pose source's noise (estimated or declared), from the newest messages."""
    for data, keys in ((robot.uncertainty, ("slip_sigma_left", "slip_sigma_right",
                                            "identifier_share")),
                       (robot.noise, ("pose_noise_m", "heading_noise_rad", None))):
        if data is None:
            continue
        try:
            v = cdr.decode_vector3_stamped(data)
        except cdr.CdrError:
            continue
        values += [(k, _number(x)) for k, x in zip(keys, (v.x, v.y, v.z), strict=True)
                   if k is not None]
        if keys[2] is None:
            values.append(("pose_noise_source", "declared" if v.z > 0.5 else "estimated"))


def _number(x: float) -> str:
    return f"{x:.6g}"


def _age(stamp_ns: int | None, now_ns: int) -> str:
    return "none" if stamp_ns is None else _number((now_ns - stamp_ns) / cdr.NS_PER_S)


def encode(statuses: Sequence[Status], stamp_ns: int, frame_id: str = "") -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` of ``statuses`` stamped ``stamp_ns``, serialized
    (CDR, little endian), with every padding byte zero: the same statuses give the same bytes
    (rclpy's serializer leaves its padding as it finds it in memory)."""
    out = _Cdr()
    sec, nanosec = divmod(int(stamp_ns), cdr.NS_PER_S)
    out.u32(sec & 0xFFFFFFFF)
    out.u32(nanosec)
    out.string(frame_id)
    out.u32(len(statuses))
    for s in statuses:
        out.raw(bytes([s.level]))
        for text in (s.name, s.message, s.hardware_id):
            out.string(text)
        out.u32(len(s.values))
        for key, value in s.values:
            out.string(key)
            out.string(value)
    return out.bytes()


class _Cdr:
    """A little-endian CDR buffer after its encapsulation header, zero-padded."""

    def __init__(self) -> None:
        self._parts = [b"\x00\x01\x00\x00"]
        self._offset = 0  # from the end of the encapsulation header

    def raw(self, data: bytes) -> None:
        self._parts.append(data)
        self._offset += len(data)

    def u32(self, value: int) -> None:
        self.raw(bytes(-self._offset & 3) + int(value).to_bytes(4, "little"))

    def string(self, text: str) -> None:
        data = text.encode().split(b"\x00", 1)[0] + b"\x00"
        self.u32(len(data))
        self.raw(data)

    def bytes(self) -> bytes:
        return b"".join(self._parts)
