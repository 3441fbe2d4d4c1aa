"""The topology file's format and its validation: plain data in, a :class:`Topology` out.

:func:`parse_topology` turns the plain data of a topology file (already loaded from YAML by
:mod:`bringup_scripts.bringup.topology_file`: this module reads no file) into the frozen
:class:`~formation_core.topology.Topology` of the laws' floor, or raises one
:class:`~formation_core.topology.TopologyError` whose message names the file, the field and the
bad value. It knows the nodes' parameter names (which are enums, which must be positive).

File format (see ``bringup_scripts/topologies/*.yaml``)::

    name: triangle                 # optional, default: the file's stem
    description: free text         # optional
    duration_s: 60                 # default run length
    rate_hz: 50                    # odometry and control rate of every robot
    defaults:                      # optional, applies to every robot
      slip: {left: 1.5, right: 1.5}
      wheel: {radius_m: 0.05, half_track_m: 0.10, max_wheel_speed_rad_s: 200}
      leader: {k10: 10}            # leader_controller parameter overrides
      follower: {k1: 0.9}          # follower_node parameter overrides
    observer: {alpha1: 800, mode: ordered}  # observer_node overrides (every follower); mode:
                                   # ordered | delay_aware | paper (docs/observer.md)
    robots:
      - name: leader
        role: leader               # exactly one leader
        initial_pose: {x: 0.2, y: 0.15, theta_deg: 30}     # or theta [rad], or [x, y, theta]
        slip: {left: 1.5, right: 1.5}
        controller: {mode: adaptive}                       # leader_controller overrides
        reference:                                         # the virtual reference robot R_r
          initial_pose: {x: 0, y: 0, theta_deg: 30}
          profile: {type: cosine, v_amp: 3.25, v_freq: 0.55, w_amp: 1.5, w_freq: 0.5}
      - name: f1
        role: follower
        initial_pose: [-0.2, 0.5, 0.087]
        offset: [-0.4, 0.1]        # desired position relative to the leader [m]
        driver: external           # sim (default) | external: a real robot's driver (docs/drivers.md)
        topics:                    # optional remaps; relative names are in the robot's namespace
          odom: driver/odom        # where the pose the laws use comes from (default odom)
          cmd_vel: driver/cmd_vel  # where commands go (default cmd_vel)
        cmd_vel_type: twist_stamped  # twist (default) | twist_stamped
        driver_timeout_s: 20       # bounded wait for an external driver's first odometry
    edges:                         # "j -> i": i hears j's estimate; "a -- b" both ways
      - leader -> f1
      - f1 -- f2
    formations:                    # named shapes for `swarm formation NAME` at runtime
      line: {f1: [-0.4, 0.0], f2: [-0.8, 0.0]}

Beyond types: every number is finite and within +-1e6, ``rate_hz`` is at most 1000, names are
short words (a robot's is a ROS namespace, the topology's names its run directory), enum-valued
node parameters (``mode``, ``offset_frame``) take one of their values, timeouts are > 0, and the
node parameters the topology sets itself (an observer's ``rate_hz``, ``neighbours``, ``leader``; a
follower's ``offset_x_m``, ``offset_y_m``) cannot be overridden. Values in messages go through a
bounded repr, so that one line stays one short line whatever the file holds.
"""
from __future__ import annotations

import difflib
import math
import re
import reprlib
from collections.abc import Mapping
from dataclasses import replace
from enum import Enum
from pathlib import Path
from typing import Any

from formation_core.follower import FollowerMode, OffsetFrame
from formation_core.kinematics import WheelGeometry
from formation_core.leader import LeaderMode
from formation_core.observer import ObserverMode
from formation_core.profiles import ProfileKind, VelocityProfile
from formation_core.slipmap import MapGrid
from formation_core.topology import (
    DEFAULT_DRIVER_TIMEOUT_S,
    REMAPPABLE,
    Driver,
    Lie,
    LinkFault,
    ReferenceSpec,
    RobotSpec,
    Role,
    Sensing,
    SlipPatch,
    SlipRamp,
    Topology,
    TopologyError,
)

NAME_PATTERN = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
MAX_NAME_LENGTH = 64  # robot names become ROS namespaces (rcl refuses names beyond ~240 characters)
# the topology's name names its run directory: a plain word, never a path
TOPOLOGY_NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
MAX_TOPIC_LENGTH = 128
MAX_MAGNITUDE = 1e6  # no length, time, gain or speed of a swarm comes near this
MAX_RATE_HZ = 1000.0  # one /clock tick per control period: periods below 1 ms are not a robot
# node parameters that must be > 0 (timeouts, rates, lengths and slip ratios)
POSITIVE_PARAMETERS = frozenset({"wheel_radius_m", "half_track_m", "slip_min", "slip_max",
                                 "initial_slip_estimate"})
POSITIVE_SUFFIXES = ("_s", "_hz")
# node parameters whose values are names of an Enum
CHOICE_PARAMETERS: Mapping[str, Mapping[str, type[Enum]]] = {
    "leader": {"mode": LeaderMode},
    "follower": {"mode": FollowerMode, "offset_frame": OffsetFrame},
    "observer": {"mode": ObserverMode},
}
# a ROS 2 topic name, absolute or relative to the robot's namespace (no substitutions)
TOPIC_PATTERN = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
MAX_FAULT_DELAY_S = 5.0  # longest sensing or link delay a file may ask for
STAMPS = ("arrival", "measurement")  # what a localization source stamps its poses with
EDGE_ARROWS = ("->", "<-", "--")
MAX_PERIOD_NS = 3600 * 10**9  # a control period of an hour: beyond, no swarm; past 2^63 ns, no clock


class EdgeText(tuple):
    """``a ARROW b`` read from an edge's text: its parts as the old pattern's groups."""

    def group(self, k: int) -> str:
        return str(self[k - 1])

    def groups(self) -> tuple[str, str, str]:
        return self[0], self[1], self[2]


def parse_edge(text: str) -> EdgeText | None:
    """``(a, arrow, b)`` of an edge written ``a -> b``, ``b <- a`` or ``a -- b`` (spaces around the
    arrow optional, none inside a name), or None. Linear in the text's length (a regular
    expression with two unbounded groups around the arrow backtracked quadratically: 35 s for a
    121 kB line)."""
    first = min(((i, a) for a in EDGE_ARROWS if (i := text.find(a)) >= 0), default=None)
    if first is None:
        return None
    at, arrow = first
    a, b = text[:at].strip(), text[at + 2:].strip()
    if not a or not b or len(a.split()) != 1 or len(b.split()) != 1:
        return None
    return EdgeText((a, arrow, b))


def _short_repr() -> reprlib.Repr:
    short = reprlib.Repr()
    short.maxlevel, short.maxstring, short.maxother = 2, 60, 60
    short.maxlist = short.maxtuple = short.maxdict = short.maxset = 5
    return short


_SHORT = _short_repr()


MAX_SHOWN = 160  # characters of a value shown in an error message


def show(value: Any) -> str:
    """A bounded, one-line repr for messages: time and length stay small whatever ``value`` is (a
    YAML alias bomb expands to 10^9 strings under plain repr; nested lists of long items add up,
    so the whole is cut too)."""
    try:
        text = _SHORT.repr(value)
    except ValueError:  # an int too long for str() (Python's 4300-digit limit), inside value
        text = "<a value too long to show>"
    if isinstance(value, int) and value.bit_length() > 64:
        text = f"<an integer of {value.bit_length()} bits>"
    return text if len(text) <= MAX_SHOWN else text[:MAX_SHOWN - 3] + "..."


def _key_text(key: Any) -> str:
    """A mapping key as a field path element: as written when it is a short printable string."""
    if isinstance(key, str) and key.isprintable() and 0 < len(key) <= MAX_NAME_LENGTH:
        return key
    return show(key)


def parse_topology(
    data: Any, source: str, node_defaults: Mapping[str, Mapping[str, Any]], *,
    set_by_topology: Mapping[str, Mapping[str, str]],
) -> Topology:
    """Validate plain topology data; ``source`` names the file in error messages.

    ``node_defaults`` maps a node kind (``leader``, ``follower``, ``observer``) to its parameter
    defaults; overrides in the file must use those names and the same value types.
    ``set_by_topology`` maps a node kind to the parameters the bringup sets from the topology
    itself, each to what the file gives instead (an override would be silently replaced, so it
    is refused).
    """
    top = _Fields(data, "", source)
    stem = source.rsplit("/", 1)[-1].rsplit(".", 1)[0]
    name = top.text("name", default=stem)
    description = top.text("description", default="")
    if "name" in top.data and not TOPOLOGY_NAME_PATTERN.match(name):
        top.fail("name", "must be a word of up to 64 letters, digits, '_', '.' or '-' (it names the "
                 "run's directory)", name)
    duration = top.number("duration_s", default=60.0, positive=True)
    rate = top.number("rate_hz", default=50.0, positive=True)
    period = 1e9 / rate
    if not (math.isfinite(period) and 1 <= round(period) <= MAX_PERIOD_NS):
        top.fail("rate_hz", "must give a control period (1 / rate_hz) of a whole number of "
                 f"nanoseconds from 1 ns to {MAX_PERIOD_NS / 1e9:g} s", rate)
    if rate > MAX_RATE_HZ:
        top.fail("rate_hz", f"must be <= {MAX_RATE_HZ:g} (one clock tick per control period)", rate)
    defaults = top.section("defaults")
    default_slip = _slip(defaults.section("slip"), (1.0, 1.0))
    default_ramp = _slip_ramp(defaults.section("slip"))
    default_sensing = _sensing(defaults.section("sensing"), Sensing())
    default_wheel = _wheel(defaults.section("wheel"), None, source)
    default_overrides = {
        kind: _overrides(defaults.section(kind), node_defaults.get(kind, {}), kind, set_by_topology)
        for kind in ("leader", "follower")
    }
    defaults.done()
    observer = _overrides(top.section("observer"), node_defaults.get("observer", {}), "observer",
                          set_by_topology)

    robots_raw = top.get("robots", required=True)
    if not isinstance(robots_raw, list) or not robots_raw:
        top.fail("robots", "must be a non-empty list of robots", robots_raw)
    robots = []
    seen: set[str] = set()
    for k, raw in enumerate(robots_raw):
        robot = _robot(
            _Fields(raw, f"robots[{k}]", source), default_slip, default_wheel, default_overrides,
            node_defaults, set_by_topology, source,
        )
        robot = _robot_faults(_Fields(raw, f"robots[{k}]", source), robot, default_ramp,
                              default_sensing)
        if robot.name in seen:
            top.fail(f"robots[{k}].name", "duplicate robot name", robot.name)
        seen.add(robot.name)
        robots.append(robot)
    leaders = [r.name for r in robots if r.role is Role.LEADER]
    if len(leaders) != 1:
        top.fail("robots", "needs exactly one robot with role: leader", leaders)

    edges = _edges(top, seen, leaders[0])
    followers = {r.name for r in robots if r.role is Role.FOLLOWER}
    formations = _formations(top.section("formations"), followers)
    patches = _slip_patches(top)
    slip_map, slip_map_file = _slip_map(top)
    links = _links(top.section("links"), edges)
    safety = (_overrides(top.section("safety"), node_defaults.get("safety", {}), "safety",
                         set_by_topology) if "safety" in top.data else None)
    late = [r.name for r in robots if r.sensing.stamp_measurement or r.sensing.latency_s > 0.0]
    if safety is not None and late:
        top.fail("safety", "the safety filter pairs poses by their arrival stamps: it cannot run "
                 f"with sensing.stamp measurement or sensing.latency_s (robots {', '.join(late)})",
                 "safety")
    top.done()
    topo = Topology(name, description, duration, rate, tuple(robots), edges, observer, formations,
                    patches, links, safety, slip_map, slip_map_file)
    _check_reachable(topo, source)
    return topo


# -- internals -------------------------------------------------------------------------------


class _Fields:
    """A mapping being read: typed access by key, path-aware errors, unknown keys rejected."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.source, self.path = source, path
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise TopologyError(
                f"{source}: {path or 'top level'}: must be a mapping (got {show(data)})")
        self.data: Mapping[Any, Any] = data
        self.used: set[str] = set()

    def where(self, key: Any) -> str:
        text = _key_text(key)
        return f"{self.path}.{text}" if self.path else text

    def fail(self, key: Any, problem: str, value: Any) -> None:
        raise TopologyError(f"{self.source}: {self.where(key)}: {problem} (got {show(value)})")

    def get(self, key: str, required: bool = False, default: Any = None) -> Any:
        self.used.add(key)
        if key not in self.data:
            if required:
                raise TopologyError(f"{self.source}: {self.where(key)}: missing required field")
            return default
        return self.data[key]

    def number(self, key: str, default: float | None = None, positive: bool = False) -> float:
        """A finite number within +-MAX_MAGNITUDE (> 0 with ``positive``)."""
        value = self.get(key, required=default is None, default=default)
        return _as_number(value, positive, lambda p, v: self.fail(key, p, v))

    def text(self, key: str, default: str | None = None) -> str:
        value = self.get(key, required=default is None, default=default)
        if not isinstance(value, str):
            self.fail(key, "must be a string", value)
        return value

    def section(self, key: str) -> _Fields:
        return _Fields(self.get(key, default={}), self.where(key), self.source)

    def done(self) -> None:
        unknown = sorted((k for k in self.data if k not in self.used), key=str)
        if unknown:
            self.fail(unknown[0], "unknown key", unknown[0])


def _as_number(value: Any, positive: bool, fail: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail("must be a number", value)
    if isinstance(value, float) and not math.isfinite(value):
        fail("must be finite", value)
    if not -MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:  # also a 400-digit int, which float() refuses
        fail(f"must be between {-MAX_MAGNITUDE:g} and {MAX_MAGNITUDE:g}", value)
    if positive and not value > 0:
        fail("must be > 0", value)
    return float(value)


def _pose(value: Any, where: _Fields, key: str) -> tuple[float, float, float]:
    if isinstance(value, list):
        if len(value) != 3:
            where.fail(key, "must be [x, y, theta] or {x, y, theta | theta_deg}", value)
        x, y, th = (_as_number(v, False, lambda p, v, k=key: where.fail(k, p, v)) for v in value)
        return x, y, th
    pose = _Fields(value, where.where(key), where.source)
    x, y = pose.number("x"), pose.number("y")
    if "theta" in pose.data and "theta_deg" in pose.data:
        pose.fail("theta", "give theta or theta_deg, not both", value)
    th = (math.radians(pose.number("theta_deg")) if "theta_deg" in pose.data
          else pose.number("theta", default=0.0))
    pose.done()
    return x, y, th


def _slip(section: _Fields, fallback: tuple[float, float]) -> tuple[float, float]:
    left = section.number("left", default=fallback[0], positive=True)
    right = section.number("right", default=fallback[1], positive=True)
    section.get("ramp")  # read by _slip_ramp
    section.done()
    return left, right


def _slip_ramp(section: _Fields) -> SlipRamp | None:
    if "ramp" not in section.data:
        return None
    ramp = section.section("ramp")
    value = SlipRamp(ramp.number("left", positive=True), ramp.number("right", positive=True),
                     ramp.number("start_s"), ramp.number("duration_s", default=0.0))
    if value.start_s < 0 or value.duration_s < 0:
        ramp.fail("start_s", "start_s and duration_s must be >= 0",
                  (value.start_s, value.duration_s))
    ramp.done()
    return value


def _sensing(section: _Fields, base: Sensing) -> Sensing:
    def nonneg(key: str, default: float) -> float:
        value = section.number(key, default=default)
        if value < 0:
            section.fail(key, "must be >= 0", value)
        return value

    stamp = section.text("stamp", default="measurement" if base.stamp_measurement else "arrival")
    if stamp not in STAMPS:
        section.fail("stamp", f"must be one of {', '.join(STAMPS)}", stamp)
    value = Sensing(nonneg("pose_noise_m", base.pose_noise_m),
                    nonneg("heading_noise_rad", base.heading_noise_rad),
                    nonneg("delay_s", base.delay_s), _seed(section, base.seed),
                    stamp == "measurement", nonneg("latency_s", base.latency_s))
    for key in ("delay_s", "latency_s"):
        if getattr(value, key) > MAX_FAULT_DELAY_S:
            section.fail(key, f"must be <= {MAX_FAULT_DELAY_S:g} s", getattr(value, key))
    if value.stamp_measurement and value.latency_s > 0.0:
        section.fail("latency_s", "is for a source that stamps on arrival (stamp: arrival): a "
                     "measurement stamp says its latency itself", value.latency_s)
    section.done()
    return value


def _seed(section: _Fields, default: int) -> int:
    value = section.get("seed", default=default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        section.fail("seed", "must be an integer >= 0", value)
    return int(value)


def _robot_faults(fields: _Fields, robot: RobotSpec, default_ramp: SlipRamp | None,
                  default_sensing: Sensing) -> RobotSpec:
    """The robot's slip ramp and sensing faults (its other fields are read by _robot)."""
    ramp = _slip_ramp(fields.section("slip")) or default_ramp
    sensing = _sensing(fields.section("sensing"), default_sensing)
    return replace(robot, slip_ramp=ramp, sensing=sensing)


def _slip_patches(top: _Fields) -> tuple[SlipPatch, ...]:
    raw = top.get("slip_patches", default=[])
    if not isinstance(raw, list):
        top.fail("slip_patches", "must be a list of {x: [min, max], y: [min, max], left, right}",
                 raw)
    out = []
    for k, item in enumerate(raw):
        patch = _Fields(item, f"slip_patches[{k}]", top.source)
        out.append(SlipPatch(patch.text("name", default=f"patch{k}"), _span(patch, "x"),
                             _span(patch, "y"), patch.number("left", positive=True),
                             patch.number("right", positive=True)))
        patch.done()
    return tuple(out)


def _slip_map(top: _Fields) -> tuple[MapGrid | None, str]:
    """The ``slip_map:`` section (issue 28): present (even empty, ``slip_map: {}``), the robots
    keep and share a slip map on its grid (docs/slip_map.md); ``file``: a saved map every robot
    starts from (relative to the topology file's directory)."""
    if "slip_map" not in top.data:
        return None, ""
    fields = top.section("slip_map")
    saved = fields.text("file", default="")
    if saved and not Path(saved).is_absolute():
        saved = str((Path(top.source).parent / saved).resolve())
    defaults = MapGrid()
    values = dict(
        cell_m=fields.number("cell_m", default=defaults.cell_m, positive=True),
        x_m=_span(fields, "x") if "x" in fields.data else defaults.x_m,
        y_m=_span(fields, "y") if "y" in fields.data else defaults.y_m,
        period_s=fields.number("period_s", default=defaults.period_s, positive=True),
        latency_s=fields.number("latency_s", default=defaults.latency_s),
        drift_per_s=fields.number("drift_per_s", default=defaults.drift_per_s))
    fields.done()
    try:
        return MapGrid(**values), saved
    except ValueError as error:
        top.fail("slip_map", str(error), top.get("slip_map"))
        raise


def _span(fields: _Fields, key: str) -> tuple[float, float]:
    value = fields.get(key, required=True)
    if not (isinstance(value, list) and len(value) == 2):
        fields.fail(key, "must be [min, max]", value)
    lo, hi = (_as_number(v, False, lambda p, v: fields.fail(key, p, v)) for v in value)
    if not lo < hi:
        fields.fail(key, "must be [min, max] with min < max", value)
    return lo, hi


def _link_fault(section: _Fields, base: LinkFault) -> LinkFault:
    drop = section.number("drop", default=base.drop)
    if not 0.0 <= drop <= 1.0:
        section.fail("drop", "must be a probability in [0, 1]", drop)
    delay = section.number("delay_s", default=base.delay_s)
    if not 0.0 <= delay <= MAX_FAULT_DELAY_S:
        section.fail("delay_s", f"must be in [0, {MAX_FAULT_DELAY_S:g}] s", delay)
    outages = base.outages
    if "outages" in section.data:
        items = []
        for o in _windows(section, "outages", "{start_s, duration_s}"):
            items.append(_window(o))
            o.done()
        outages = tuple(items)
    lies = base.lies
    if "lies" in section.data:
        found = []
        for o in _windows(section, "lies", "{start_s, duration_s, x, y, v, omega, shift_m}"):
            start, length = _window(o)
            values = {key: o.number(key) if key in o.data else None
                      for key in ("x", "y", "v", "omega")}
            shift = (0.0, 0.0)
            if "shift_m" in o.data:
                raw_shift = o.get("shift_m")
                if not (isinstance(raw_shift, list) and len(raw_shift) == 2):
                    o.fail("shift_m", "must be [dx, dy]", raw_shift)
                shift = tuple(_as_number(v, False, lambda p, v: o.fail("shift_m", p, v))
                              for v in raw_shift)  # type: ignore[assignment]
            o.done()
            found.append(Lie(start, length, shift_m=shift, **values))
        lies = tuple(found)
    value = LinkFault(drop, delay, outages, _seed(section, base.seed), lies)
    return value


def _windows(section: _Fields, key: str, shape: str) -> list[_Fields]:
    """The items of a list of time windows under ``key`` (outages, lies)."""
    raw = section.get(key)
    if not isinstance(raw, list):
        section.fail(key, f"must be a list of {shape}", raw)
    return [_Fields(item, section.where(f"{key}[{k}]"), section.source)
            for k, item in enumerate(raw)]


def _window(o: _Fields) -> tuple[float, float]:
    """(start_s >= 0, duration_s > 0) of a time window."""
    start, length = o.number("start_s"), o.number("duration_s", positive=True)
    if start < 0:
        o.fail("start_s", "must be >= 0", start)
    return start, length


def _links(section: _Fields, edges: tuple[tuple[str, str], ...]) -> tuple:
    """``links: {drop, delay_s, outages, seed, edges: {"j -> i": {...}}}``: the top-level values
    apply to every edge, ``edges`` overrides single ones."""
    per_edge = section.section("edges")
    base = _link_fault(section, LinkFault())
    section.done()
    out = {edge: base for edge in edges} if not base.is_perfect else {}
    for key in sorted(per_edge.data, key=str):
        match = parse_edge(key) if isinstance(key, str) else None
        if match is None or match.group(2) != "->":
            per_edge.fail(str(key), "must name one edge as 'j -> i'", key)
        edge = (match.group(1), match.group(3))  # type: ignore[union-attr]
        if edge not in edges:
            per_edge.fail(key, "not an edge of this topology", key)
        edge_fields = per_edge.section(key)
        out[edge] = _link_fault(edge_fields, base)
        edge_fields.done()
    per_edge.done()
    return tuple(sorted((e, f) for e, f in out.items() if not f.is_perfect))


def _wheel(section: _Fields, fallback: WheelGeometry | None, source: str) -> WheelGeometry:
    base = fallback or WheelGeometry(0.05, 0.10, 200.0)
    geometry = WheelGeometry(
        section.number("radius_m", default=base.radius_m, positive=True),
        section.number("half_track_m", default=base.half_track_m, positive=True),
        section.number("max_wheel_speed_rad_s", default=base.max_wheel_speed_rad_s, positive=True),
    )
    section.done()
    return geometry


def _unknown(key: Any, allowed: Mapping[str, Any]) -> str:
    """Why ``key`` is refused, with the nearest known names (the whole list would not be a line)."""
    near = difflib.get_close_matches(str(key), sorted(allowed), n=3, cutoff=0.5)
    hint = f"did you mean {', '.join(near)}?" if near else f"{len(allowed)} known"
    return f"unknown parameter ({hint} See swarm_ros/defaults.yaml)"


def _overrides(
    section: _Fields, allowed: Mapping[str, Any], kind: str,
    set_by_topology: Mapping[str, Mapping[str, str]],
) -> tuple[tuple[str, Any], ...]:
    """Parameter overrides of node ``kind``: known names, the defaults' types, sane values."""
    out = []
    managed = set_by_topology.get(kind, {})
    choices = CHOICE_PARAMETERS.get(kind, {})
    for key in sorted(section.data, key=str):
        if key not in allowed:
            section.fail(key, _unknown(key, allowed), key)
        if key in managed:
            section.fail(key, f"set by the topology (give {managed[key]} instead)", section.get(key))
        value, default = section.get(key), allowed[key]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                section.fail(key, "must be true or false", value)
        elif isinstance(default, (int, float)):
            positive = key in POSITIVE_PARAMETERS or key.endswith(POSITIVE_SUFFIXES)
            value = _as_number(value, positive, lambda p, v, k=key: section.fail(k, p, v))
        elif isinstance(default, str) and not isinstance(value, str):
            section.fail(key, "must be a string", value)
        if key in choices and value not in {c.value for c in choices[key]}:
            section.fail(key, f"must be one of {', '.join(c.value for c in choices[key])}", value)
        out.append((str(key), value))
    return tuple(out)


def _robot(
    fields: _Fields,
    default_slip: tuple[float, float],
    default_wheel: WheelGeometry,
    default_overrides: Mapping[str, tuple[tuple[str, Any], ...]],
    node_defaults: Mapping[str, Mapping[str, Any]],
    set_by_topology: Mapping[str, Mapping[str, str]],
    source: str,
) -> RobotSpec:
    name = fields.text("name")
    if not NAME_PATTERN.match(name):
        fields.fail("name", "must start with a letter and use only letters, digits and _", name)
    if len(name) > MAX_NAME_LENGTH:
        fields.fail("name", f"must be at most {MAX_NAME_LENGTH} characters (a ROS namespace)", name)
    role_raw = fields.text("role")
    try:
        role = Role(role_raw)
    except ValueError:
        fields.fail("role", "must be leader or follower", role_raw)
    pose = _pose(fields.get("initial_pose", required=True), fields, "initial_pose")
    slip = _slip(fields.section("slip"), default_slip)
    wheel = _wheel(fields.section("wheel"), default_wheel, source)
    kind = role.value
    controller = dict(default_overrides[kind])
    controller.update(_overrides(fields.section("controller"), node_defaults.get(kind, {}), kind,
                                 set_by_topology))
    offset = None
    reference = None
    if role is Role.FOLLOWER:
        offset = _offset(fields.get("offset", required=True), fields, "offset")
        if "reference" in fields.data:
            fields.fail("reference", "only the leader has a reference robot", fields.data["reference"])
    else:
        if "offset" in fields.data:
            fields.fail("offset", "the leader has no formation offset", fields.data["offset"])
        if "reference" in fields.data:
            reference = _reference(fields.section("reference"))
    driver_raw = fields.text("driver", default=Driver.SIM.value)
    try:
        driver = Driver(driver_raw)
    except ValueError:
        fields.fail("driver", "must be sim or external", driver_raw)
    remaps = _remaps(fields.section("topics"), name)
    stamped = _cmd_vel_type(fields, controller)
    controller.pop("cmd_vel_stamped", None)
    timeout = fields.number("driver_timeout_s", default=DEFAULT_DRIVER_TIMEOUT_S, positive=True)
    if "driver_timeout_s" in fields.data and driver is not Driver.EXTERNAL:
        fields.fail("driver_timeout_s", "only a robot with driver: external waits for a driver",
                    fields.data["driver_timeout_s"])
    fields.get("sensing")  # read by _robot_faults
    fields.done()
    return RobotSpec(name, role, pose, slip, wheel, offset, tuple(sorted(controller.items())),
                     reference, driver, remaps, stamped, timeout)


def _remaps(section: _Fields, robot: str) -> tuple[tuple[str, str], ...]:
    out = []
    for key in sorted(section.data, key=str):
        if key not in REMAPPABLE:
            section.fail(key, f"not a remappable topic (remappable: {', '.join(REMAPPABLE)})", key)
        value = section.text(key)
        if len(value) > MAX_TOPIC_LENGTH:
            section.fail(key, f"must be at most {MAX_TOPIC_LENGTH} characters", value)
        if not TOPIC_PATTERN.match(value):
            section.fail(key, "must be a ROS topic name like driver/odom or /mocap/r1/odom", value)
        absolute = value if value.startswith("/") else f"/{robot}/{value}"
        if absolute != f"/{robot}/{key}":
            out.append((str(key), absolute))
    section.done()
    if len({topic for _, topic in out}) < len(out):
        section.fail(out[0][0], "odom and cmd_vel must be different topics", dict(out))
    return tuple(out)


def _cmd_vel_type(fields: _Fields, controller: dict[str, Any]) -> bool:
    """Whether commands are TwistStamped: ``cmd_vel_type`` (or the older ``cmd_vel_stamped``
    controller parameter; both given must agree)."""
    legacy = controller.get("cmd_vel_stamped")
    if "cmd_vel_type" not in fields.data:
        return bool(legacy)
    kind = fields.text("cmd_vel_type")
    if kind not in ("twist", "twist_stamped"):
        fields.fail("cmd_vel_type", "must be twist or twist_stamped", kind)
    stamped = kind == "twist_stamped"
    if legacy is not None and bool(legacy) != stamped:
        fields.fail("cmd_vel_type", "contradicts controller.cmd_vel_stamped", kind)
    return stamped


def _reference(fields: _Fields) -> ReferenceSpec:
    pose = _pose(fields.get("initial_pose", default=[0.0, 0.0, 0.0]), fields, "initial_pose")
    prof = fields.section("profile")
    kind_raw = prof.text("type", default="cosine")
    try:
        kind = ProfileKind(kind_raw)
    except ValueError:
        prof.fail("type", f"must be one of {', '.join(k.value for k in ProfileKind)}", kind_raw)
    values = {key: prof.number(key, default=0.0)
              for key in ("v_amp", "v_freq", "v_offset", "w_amp", "w_freq", "w_offset")}
    prof.done()
    fields.done()
    return ReferenceSpec(pose, VelocityProfile(kind, **values))


def _offset(raw: Any, fields: _Fields, key: str) -> tuple[float, float]:
    if isinstance(raw, Mapping):
        off = _Fields(raw, fields.where(key), fields.source)
        value = (off.number("x"), off.number("y"))
        off.done()
        return value
    if isinstance(raw, list) and len(raw) == 2:
        x, y = (_as_number(v, False, lambda p, v: fields.fail(key, p, v)) for v in raw)
        return x, y
    fields.fail(key, "must be [dx, dy] or {x, y}", raw)
    raise AssertionError  # unreachable: fail raises


def _formations(fields: _Fields, followers: set[str]) -> tuple:
    shapes = []
    for shape in sorted(fields.data, key=str):
        if not isinstance(shape, str) or not NAME_PATTERN.match(shape) or shape == "initial":
            fields.fail(shape, "a formation name must be a word other than 'initial'", shape)
        section = fields.section(shape)
        offsets = []
        for robot in sorted(section.data, key=str):
            if robot not in followers:
                section.fail(robot, "not a follower of this topology", robot)
            offsets.append((robot, _offset(section.get(robot), section, robot)))
        if not offsets:
            fields.fail(shape, "a formation needs at least one follower offset", {})
        shapes.append((shape, tuple(offsets)))
    return tuple(shapes)


def _edges(top: _Fields, names: set[str], leader: str) -> tuple[tuple[str, str], ...]:
    raw = top.get("edges", default=[])
    if not isinstance(raw, list):
        top.fail("edges", "must be a list like ['leader -> f1', 'f1 -- f2']", raw)
    edges: list[tuple[str, str]] = []
    seen: set[tuple[str, str]] = set()
    for k, text in enumerate(raw):
        key = f"edges[{k}]"
        match = parse_edge(text) if isinstance(text, str) else None
        if match is None:
            top.fail(key, "must read 'a -> b' (b hears a), 'b <- a' or 'a -- b'", text)
        a, arrow, b = match.groups()  # type: ignore[union-attr]
        for end in (a, b):
            if end not in names:
                top.fail(key, f"unknown robot {show(end)}", text)
        if a == b:
            top.fail(key, "self-loop: a robot cannot hear itself", text)
        pairs = {"->": [(a, b)], "<-": [(b, a)], "--": [(a, b), (b, a)]}[arrow]
        for j, i in pairs:
            if i == leader:
                top.fail(key, "the leader hears no one: edges may only leave it", text)
            if (j, i) not in seen:
                seen.add((j, i))
                edges.append((j, i))
    return tuple(edges)


def _check_reachable(topo: Topology, source: str) -> None:
    reached = {topo.leader.name}
    frontier = [topo.leader.name]
    heard_by = topo.out_neighbours
    while frontier:
        j = frontier.pop()
        for b in heard_by.get(j, ()):
            if b not in reached:
                reached.add(b)
                frontier.append(b)
    cut_off = [r.name for r in topo.followers if r.name not in reached]
    if cut_off:
        raise TopologyError(
            f"{source}: edges: no directed path from the leader {topo.leader.name!r} to "
            f"{', '.join(cut_off)} (got {len(topo.edges)} edges)"
        )
