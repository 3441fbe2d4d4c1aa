"""The swarm's topology model: robots, roles, poses, offsets, slip, wheels and who hears whom.

Frozen dataclasses only: :class:`Topology` and its parts, as the bringup, the nodes' parameter
mapping (``swarm_ros.params``) and the model (``formation_core.swarm_model``) read them. The file
format and its validation (what turns a YAML file's plain data into a :class:`Topology`, or one
:class:`TopologyError`) are the bringup's: ``bringup_scripts/bringup/topology_parser.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_core.kinematics import WheelGeometry
from formation_core.profiles import VelocityProfile
from formation_core.slipmap import MapGrid

REMAPPABLE = ("odom", "cmd_vel")  # the topics a driver may publish or take under other names
DEFAULT_DRIVER_TIMEOUT_S = 20.0


class TopologyError(ValueError):
    """A topology file that cannot describe a swarm; the message is one line."""


def hop_depths(edges: tuple[tuple[str, str], ...] | list[tuple[str, str]], leader: str
               ) -> dict[str, int]:
    """Hops from ``leader`` to every robot it reaches along ``edges`` ((j, i): i hears j),
    breadth first: the leader 0, a pinned follower 1, ... Robots it does not reach are left out.

    An ordered observer (:class:`formation_core.observer.ObserverMode`) at depth d waits for the
    estimates of this tick of its in-neighbours of depth < d: every such wait goes to a strictly
    smaller depth, so the waits form no cycle, whatever cycles the graph has.
    """
    heard_by: dict[str, list[str]] = {}
    for a, b in edges:
        heard_by.setdefault(a, []).append(b)
    depth = {leader: 0}
    frontier = [leader]
    while frontier:  # each edge is looked at once: linear in the graph's size
        nxt = []
        for j in frontier:
            for b in heard_by.get(j, ()):
                if b not in depth:
                    depth[b] = depth[j] + 1
                    nxt.append(b)
        frontier = nxt
    return depth


class Role(str, Enum):
    LEADER = "leader"
    FOLLOWER = "follower"


class Driver(str, Enum):
    SIM = "sim"  # bringup starts sim_robot for it
    EXTERNAL = "external"  # a driver started elsewhere (a real robot, another simulator)


@dataclass(frozen=True)
class ReferenceSpec:
    """The leader's virtual reference robot R_r."""

    initial_pose: tuple[float, float, float]
    profile: VelocityProfile


@dataclass(frozen=True)
class SlipRamp:
    """The robot's own slip moves linearly to (left, right) over [start_s, start_s + duration_s]."""

    left: float
    right: float
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class SlipPatch:
    """A rectangle of the world with its own per-wheel slip, for every robot inside it."""

    name: str
    x: tuple[float, float]
    y: tuple[float, float]
    left: float
    right: float


@dataclass(frozen=True)
class Sensing:
    """What the localization source of a robot gets wrong, and what its controllers know of it.

    Simulated: Gaussian pose noise and a measurement delay (the pose published at t is the one
    of t - delay_s), stamped with the time its pose was measured (``stamp_measurement``: what a
    good localization source does) or with the time it is published (the arrival). Known to the
    controllers: ``latency_s``, the latency of a source that stamps on arrival (0: none known).
    """

    pose_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    delay_s: float = 0.0
    seed: int = 0
    stamp_measurement: bool = False
    latency_s: float = 0.0


@dataclass(frozen=True)
class Lie:
    """A window in which a link delivers false estimates (a lying or broken neighbour, for
    tests and benchmarks of the observer's resilience, docs/observer.md). Each value given
    replaces the estimate's (None: kept); ``shift_m`` moves the pose. Speeds replaced give the
    pose the rates they imply, and v', omega' 0."""

    start_s: float
    duration_s: float
    x: float | None = None
    y: float | None = None
    v: float | None = None
    omega: float | None = None
    shift_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class LinkFault:
    """Faults of one communication link (a neighbour's estimate as its receiver gets it)."""

    drop: float = 0.0  # probability that a message is lost
    delay_s: float = 0.0  # added latency
    outages: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s): nothing gets through
    seed: int = 0
    lies: tuple[Lie, ...] = ()  # windows of false estimates

    @property
    def is_perfect(self) -> bool:
        return self.drop == 0.0 and self.delay_s == 0.0 and not self.outages and not self.lies


@dataclass(frozen=True)
class RobotSpec:
    """One robot of the swarm. Lengths in m, angles in rad."""

    name: str
    role: Role
    initial_pose: tuple[float, float, float]
    slip: tuple[float, float]
    wheel: WheelGeometry
    offset: tuple[float, float] | None = None
    controller: tuple[tuple[str, Any], ...] = ()
    reference: ReferenceSpec | None = None
    driver: Driver = Driver.SIM
    # remapped topics: (odom | cmd_vel, absolute name), only those that differ from the default
    remaps: tuple[tuple[str, str], ...] = ()
    cmd_vel_stamped: bool = False
    driver_timeout_s: float = DEFAULT_DRIVER_TIMEOUT_S
    slip_ramp: SlipRamp | None = None
    sensing: Sensing = Sensing()

    @property
    def controller_overrides(self) -> dict[str, Any]:
        return dict(self.controller)

    def topic(self, name: str) -> str:
        """The absolute name of this robot's topic ``name`` (remapped where the file says so)."""
        return dict(self.remaps).get(name, f"/{self.name}/{name}")


@dataclass(frozen=True)
class Topology:
    """A validated swarm: every follower has a directed path from the leader."""

    name: str
    description: str
    duration_s: float
    rate_hz: float
    robots: tuple[RobotSpec, ...]
    edges: tuple[tuple[str, str], ...]  # (j, i): i hears j
    observer: tuple[tuple[str, Any], ...] = field(default=())
    # named shapes that can be switched to at runtime: name -> ((follower, (dx, dy)), ...)
    formations: tuple[tuple[str, tuple[tuple[str, tuple[float, float]], ...]], ...] = field(
        default=()
    )
    slip_patches: tuple[SlipPatch, ...] = ()
    links: tuple[tuple[tuple[str, str], LinkFault], ...] = ()  # every edge with a fault
    safety: tuple[tuple[str, Any], ...] | None = None  # safety_filter parameters; None: off
    slip_map: MapGrid | None = None  # the robots keep and share a slip map (issue 28); None: off
    slip_map_file: str = ""  # a saved slip map every robot starts from ("": none)

    def link(self, j: str, i: str) -> LinkFault:
        """The faults of the link on which ``i`` hears ``j`` (perfect unless the file says)."""
        return dict(self.links).get((j, i), LinkFault())

    def formation(self, name: str) -> dict[str, tuple[float, float]]:
        """Offsets of the named shape (``initial``: the robots' own offsets)."""
        if name == "initial":
            return {r.name: r.offset for r in self.followers if r.offset is not None}
        for shape, offsets in self.formations:
            if shape == name:
                return dict(offsets)
        raise KeyError(name)

    @cached_property
    def leader(self) -> RobotSpec:
        return next(r for r in self.robots if r.role is Role.LEADER)

    @cached_property
    def _hearing(self) -> dict[str, tuple[str, ...]]:
        """Each robot's in-neighbours among the followers, in edge order (one pass over the
        edges: a 5000-robot chain asked robot by robot was 25 million comparisons)."""
        leader = self.leader.name
        out: dict[str, list[str]] = {}
        for j, i in self.edges:
            if j != leader:
                out.setdefault(i, []).append(j)
        return {i: tuple(js) for i, js in out.items()}

    @cached_property
    def _edge_set(self) -> frozenset[tuple[str, str]]:
        return frozenset(self.edges)

    @cached_property
    def out_neighbours(self) -> dict[str, tuple[str, ...]]:
        """Who hears each robot (the robots its estimate or state goes to), in edge order."""
        out: dict[str, list[str]] = {}
        for j, i in self.edges:
            out.setdefault(j, []).append(i)
        return {j: tuple(i) for j, i in out.items()}

    @property
    def followers(self) -> tuple[RobotSpec, ...]:
        return tuple(r for r in self.robots if r.role is Role.FOLLOWER)

    def robot(self, name: str) -> RobotSpec:
        for r in self.robots:
            if r.name == name:
                return r
        raise KeyError(name)

    def in_neighbours(self, name: str) -> tuple[str, ...]:
        """Followers whose estimates ``name`` hears (the leader excluded: see :meth:`pinned`)."""
        return self._hearing.get(name, ())

    def upstream(self, name: str, depth: dict[str, int] | None = None) -> tuple[str, ...]:
        """The in-neighbours of ``name`` nearer the leader than it (fewer hops, :func:`hop_depths`;
        ``depth``: those already computed): the sources whose estimate of this very tick an
        ordered observer waits for."""
        if depth is None:
            depth = hop_depths(self.edges, self.leader.name)
        return tuple(j for j in self.in_neighbours(name) if depth.get(j, -1) < depth.get(name, -1)
                     and j in depth)

    def pinned(self, name: str) -> bool:
        """Whether follower ``name`` hears the leader's own state (a_i0 = 1)."""
        return (self.leader.name, name) in self._edge_set

    def is_undirected(self) -> bool:
        among = {(j, i) for j, i in self.edges if self.leader.name not in (j, i)}
        return all((i, j) in among for j, i in among)

    def pinning_matrix(self) -> NDArray[np.float64]:
        """H = L + diag(a_10..a_N0) over the followers, in file order (SPEC 3)."""
        names = [r.name for r in self.followers]
        index = {n: k for k, n in enumerate(names)}
        h = np.zeros((len(names), len(names)))
        for n in names:
            i = index[n]
            for j in self.in_neighbours(n):
                h[i, index[j]] -= 1.0
                h[i, i] += 1.0
            if self.pinned(n):
                h[i, i] += 1.0
        return h
