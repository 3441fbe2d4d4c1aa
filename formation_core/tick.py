"""The swarm's one tick, over a batch axis: what every run of a batch does from t_{k-1} to t_k.

:func:`tick` is the tick: :class:`formation_core.batch.BatchStepper` runs it for B runs of a
scenario in lockstep, the numpy model (:func:`formation_core.swarm_model.simulate_swarm`) for
one, and the compiled engine (:mod:`batch_engine.kernel`) traces it once for its steady ticks.
Arrays are ``(B, N, ...)`` with the robots in the model's order (leader first). Every robot's
step is the nodes' own (:mod:`formation_core.steps`), on arrays over the runs; robots whose
parameters are the same (gains, geometry, modes: :class:`BatchLayout`) are stepped together, so
a swarm of one kind is stepped as one array. One tick of period h at t_k = k h, with exactly the
timing of the ROS graph:

1. every plant integrates [t_{k-1}, t_k] under its held wheel command and reports odometry at
   t_k (pose, and the twist of that last interval); the reference robot, the same in every run,
   is the runner's (:class:`TickInputs`);
2. every observer that has started steps to t_k from what was stamped t_{k-1} (neighbours'
   estimates, the leader's odometry if pinned; the leader's acceleration is the difference of
   its last two); one that has heard nothing yet waits, and starts from the mean of what it
   hears. In the ordered mode (the default, :class:`formation_core.observer.ObserverMode`) the
   observers step depth by depth instead, each from its upstream sources' estimates of t_k
   itself (the leader's odometry of t_k for a pinned one). Who hears whom at which tick depends
   only on the topology, so it is the same in every run;
3. every controller answers odometry(t_k) with a command held over [t_k, t_{k+1}], evaluated half
   a period ahead with ZOH compensation (not on its first command, whose period it cannot know
   yet), and from its second command on updates its slip estimate with the period that ended;
4. the report's sums of squared errors (:class:`BatchMetrics`) take the tick.

The plant moves along one exact arc per control period where its slip is constant (the
runner's ``substep_s`` may cut it into pieces: only rounding differs), and in pieces of
``substep_s``, sampling the slip at each one's start as the sim does, wherever a robot's slip
varies (a ramp, patches: the same field in every run, :func:`true_slip`).

What the tick does not do that a node does: restart an observer whose estimate turned
non-finite (a node's observer does, :func:`formation_core.steps.observe`; here the estimate
stays non-finite, and so do the metrics of that run).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_core import metrics, observer, slipmap
from formation_core.adaptation import SlipEvidence, first_evidence
from formation_core.angles import stack_last
from formation_core.follower import FollowerMode, target_of
from formation_core.kinematics import ConstantSlip, SlipField, WheelGeometry, integrate_pose, plant_wheels
from formation_core.leader import LeaderMode, lateral_weight, lyapunov_v2
from formation_core.observer import EstimateArrays, ObserverMode
from formation_core.scenario import BatchError, RobotConfig, SwarmConfig
from formation_core.slipmap import MapGrid, MapState, SlipMap
from formation_core.steps import ControllerStep, MapInputs, follower_step, leader_step
from formation_core.topology import Role, hop_depths

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def ordered_robots(config: SwarmConfig) -> list[RobotConfig]:
    """The model's robot order: the leader first, then the others in config order."""
    robots = list(config.robots)
    leaders = [k for k, r in enumerate(robots) if r.role is Role.LEADER]
    if len(leaders) != 1:
        raise BatchError(f"the scenario needs exactly one leader, got {len(leaders)}")
    robots.insert(0, robots.pop(leaders[0]))
    return robots


def law_of(mode: LeaderMode) -> LeaderMode:
    """The law a leader mode runs, whether it adapts or not (:attr:`BatchRuns.adaptive` says)."""
    if mode in (LeaderMode.PAPER, LeaderMode.PAPER_FIXED):
        return LeaderMode.PAPER
    return LeaderMode.OPEN_LOOP if mode is LeaderMode.OPEN_LOOP else LeaderMode.ADAPTIVE


Group = tuple[NDArray[np.intp], RobotConfig]  # robots stepped together, and one of them

# what followers stepped together share: their controller's and their observer's parameters
CONTROLLER_KEYS = ("follower_gains", "geometry", "zoh_compensation", "offset_frame",
                   "adaptation_max_error_m", "identifier")
OBSERVER_KEYS = ("observer_gains", "observer_mode")


@dataclass(frozen=True)
class BatchLayout:
    """What the runs share: one leader, F followers, who hears whom, and which robots are stepped
    together (the same parameters: one group each when the swarm is of one kind)."""

    leader: RobotConfig
    followers: list[RobotConfig]
    sources: NDArray[np.intp]  # (F, S): node index (0 leader, 1 + f follower f) of each source
    weights: FloatArray  # (F, S): a_ij, a_i0; zero for padding
    offsets: FloatArray  # (F, 2)
    leader_law: LeaderMode = LeaderMode.ADAPTIVE  # law_of(the leader's mode)
    controllers: tuple[Group, ...] = ()  # followers (indices into followers) by CONTROLLER_KEYS
    observers: tuple[Group, ...] = ()  # followers by OBSERVER_KEYS
    plants: tuple[tuple[NDArray[np.intp], WheelGeometry], ...] = ()  # robots by geometry
    varying: tuple[tuple[int, SlipField], ...] = ()  # robots whose slip is not constant
    # the ordered observer's (ObserverMode.ORDERED): which sources are upstream (F, S), and the
    # followers of each hop depth 1, 2, ... in turn (formation_core.topology.hop_depths)
    upstream: BoolArray | None = None
    levels: tuple[NDArray[np.intp], ...] = ()
    # the slip map (issue 28; None: off), what every robot starts with, and each robot's
    # in-neighbours (node indices, in edge order): whose maps it merges
    slip_map: MapGrid | None = None
    slip_map_known: SlipMap | None = None
    map_sources: tuple[tuple[int, ...], ...] = ()

    @property
    def ordered(self) -> bool:
        """Whether the followers' observers answer in the graph's order within a tick."""
        return any(first.observer_mode is ObserverMode.ORDERED for _, first in self.observers)

    @property
    def robots(self) -> list[RobotConfig]:
        """Every robot in the model's order: the leader, then the followers."""
        return [self.leader, *self.followers]

    @property
    def identifying(self) -> bool:
        """Whether some robot identifies its slip from motion (the state then carries evidence)."""
        return any(r.identifier is not None for r in self.robots)

    def uniform(self) -> str:
        """Why the swarm is not of one kind (one geometry, one set of follower parameters,
        constant slip), or "" if it is: what the compiled kernel needs."""
        if self.varying:
            names = ", ".join(self.robots[j].name for j, _ in self.varying)
            return f"the slip of {names} varies (a ramp or patches)"
        if self.slip_map is not None:
            return "the robots keep a slip map"
        for groups, what in ((self.plants, "wheel geometries"), (self.controllers, "controllers"),
                             (self.observers, "observers")):
            if len(groups) > 1:
                return f"the robots have {len(groups)} different {what}"
        return ""


def _groups(robots: Sequence[RobotConfig], keys: Sequence[str]) -> tuple[Group, ...]:
    """``robots`` grouped by the values of ``keys``, in order of first appearance."""
    found: dict[str, list[int]] = {}
    for k, r in enumerate(robots):
        found.setdefault(repr([getattr(r, key) for key in keys]), []).append(k)
    return tuple((np.array(members, dtype=np.intp), robots[members[0]])
                 for members in found.values())


def layout(config: SwarmConfig) -> BatchLayout:
    """The :class:`BatchLayout` of ``config``; :class:`BatchError` for what the batch cannot run."""
    robots = ordered_robots(config)
    leader, followers = robots[0], robots[1:]
    index = {r.name: k for k, r in enumerate(robots)}
    lists = []
    for f, r in enumerate(followers, start=1):
        heard = [(index[j], 1.0) for j, i in config.edges if index[i] == f and index[j] != 0]
        if any(index[j] == 0 and index[i] == f for j, i in config.edges):
            heard.append((0, r.leader_weight))  # the leader's state comes after the neighbours
        lists.append(heard)
    width = max((len(h) for h in lists), default=1) or 1
    sources = np.zeros((len(followers), width), dtype=np.intp)
    weights = np.zeros((len(followers), width))
    for f, heard in enumerate(lists):
        for s, (j, w) in enumerate(heard):
            sources[f, s], weights[f, s] = j, w
    offsets = np.array([r.offset for r in followers], dtype=float).reshape(len(followers), 2)
    plants = tuple((members, r.geometry) for members, r in _groups(robots, ("geometry",)))
    varying = tuple((k, r.slip) for k, r in enumerate(robots) if not isinstance(r.slip, ConstantSlip))
    observers = _groups(followers, OBSERVER_KEYS)
    upstream, levels = None, ()
    if any(first.observer_mode is ObserverMode.ORDERED for _, first in observers):
        if len({r.observer_mode for r in followers}) > 1:
            raise BatchError("the ordered observer needs every follower in that mode")
        hops = hop_depths(list(config.edges), leader.name)
        depth = np.array([hops.get(r.name, 0) for r in robots], dtype=np.intp)
        upstream = (depth[sources] < depth[1:, None]) & (weights > 0.0)
        levels = tuple(np.flatnonzero(depth[1:] == d) for d in range(1, int(depth.max()) + 1)
                       if (depth[1:] == d).any())
    map_sources = tuple(tuple(index[j] for j, i in config.edges if index[i] == k)
                        for k in range(len(robots)))
    return BatchLayout(leader, followers, sources, weights, offsets, law_of(leader.leader_mode),
                       _groups(followers, CONTROLLER_KEYS), observers, plants, varying,
                       upstream, levels, config.slip_map, config.slip_map_known, map_sources)


@dataclass
class BatchState:
    """Everything that carries over from one tick to the next, (B, N, ...) robot-major."""

    pose: FloatArray
    twist: FloatArray  # v, omega of the interval that ended at this tick
    wheels: FloatArray  # held wheel commands
    mu_hat: FloatArray
    estimate: EstimateArrays  # (B, F, ...) the followers' observers
    started: BoolArray  # (F,) has an estimate (the same in every run)
    stepped: BoolArray  # (F,) has commanded before
    offset_world: FloatArray  # (B, F, 2)
    leader_odom: EstimateArrays | None = None  # the leader's odometry of the last tick
    evidence: SlipEvidence | None = None  # (B, N, ...) the slip identifiers' (None: off)
    leader_twist: FloatArray | None = None
    maps: MapState | None = None  # (B, N, ...) the robots' slip maps (None: off)
    published: SlipMap | None = None  # (B, N, C, 2) each robot's last published map
    published_s: FloatArray | None = None  # (N,) its stamp [s] (-inf: none yet)
    merged_s: FloatArray | None = None  # (N, N) [i, j]: the stamp of j's map i merged last


def initial_state(lay: BatchLayout, initial_pose: FloatArray, adaptive: BoolArray) -> BatchState:
    """The state before tick 0 of runs starting at ``initial_pose`` (B, N, 3), each robot
    adapting where ``adaptive`` (B, N) says (one that does not believes mu_hat = 1, but an
    open-loop leader, which keeps its initial estimate)."""
    B, F = np.shape(adaptive)[0], len(lay.followers)
    N = F + 1
    pose = robot_major((B, N, 3))
    pose[...] = initial_pose
    mu_hat = robot_major((B, N, 2))
    for k, r in enumerate(lay.robots):  # fixed modes believe mu = 1
        keeps = k == 0 and lay.leader_law is LeaderMode.OPEN_LOOP  # its initial estimate
        mu_hat[:, k] = np.where(adaptive[:, k] | keeps, r.initial_slip_estimate, 1.0)[:, None]
    estimate = EstimateArrays(robot_major((B, F, 3)), robot_major((B, F, 3)),
                              *(robot_major((B, F)) for _ in range(4)))
    evidence = _first_evidence(lay, pose, mu_hat) if lay.identifying else None
    state = BatchState(pose, robot_major((B, N, 2)), robot_major((B, N, 2)), mu_hat, estimate,
                       np.zeros(F, dtype=bool), np.zeros(F, dtype=bool), robot_major((B, F, 2)),
                       evidence=evidence)
    if lay.slip_map is not None:
        state.maps = slipmap.first_state(lay.slip_map, lay.slip_map_known, (B, N))
        state.published = SlipMap(*(np.array(a) for a in state.maps.map))
        state.published_s = np.full(N, -np.inf)
        state.merged_s = np.full((N, N), -np.inf)
    return state


def _first_evidence(lay: BatchLayout, pose: FloatArray, mu_hat: FloatArray) -> SlipEvidence:
    """The identifiers' evidence before tick 0, as a robot's first step leaves it (each robot's
    own gains; a robot that does not identify never reads its columns)."""
    fields = [robot_major(np.shape(pose)[:2] + (3 if name == "pose" else 2,))
              for name in SlipEvidence._fields]
    out = SlipEvidence(*fields)
    for k, r in enumerate(lay.robots):
        if r.identifier is None:
            continue
        first = first_evidence(pose[:, k], mu_hat[:, k] * 0.0, mu_hat[:, k], r.identifier,
                               r.geometry.half_track_m)
        for a, b in zip(out, first, strict=True):
            a[:, k] = b
    return out


def _late_sum(late: Any, total: Any, square: Any) -> Any:
    """``total + square`` where ``late`` holds (the tick counts after 10 s), else ``total``."""
    if isinstance(late, (bool, np.bool_)):
        return total + square if late else total
    return np.where(late, total + square, total)


class BatchMetrics:
    """Sums of squared errors per run, tick by tick, as the report computes them from a bag:
    e_0 = |p_0 - p_r| for the leader, e_i = |p_0 + Delta_i - p_i| for follower i, whose offset is
    held at its first value before its first command; "late" from ``late_tick`` on."""

    def __init__(self, runs: int, followers: int, late_tick: int) -> None:
        self.late_tick = late_tick
        self.leader = np.zeros(runs)
        self.leader_late = np.zeros(runs)
        self.formation = np.zeros((runs, followers))
        self.formation_late = np.zeros((runs, followers))
        self.first_offset = robot_major((runs, followers, 2))
        self.has_offset = np.zeros(followers, dtype=bool)
        # ticks before every follower has an offset: (k, p_0 - p_i, offsets, which are known)
        self.pending: list[tuple[int, FloatArray, FloatArray, BoolArray]] = []

    def add(self, k: int, pose: FloatArray, reference: FloatArray, offset_world: FloatArray,
            commanded: BoolArray, late: Any) -> None:
        """Tick k: poses (B, N, 3), R_r's pose (3,), the followers' offsets (B, F, 2), who has
        commanded (F,), and whether k >= late_tick (a traced truth value, when traced)."""
        e0 = metrics.position_error(pose[:, 0, :2], reference[..., :2])
        self.leader += e0 * e0
        self.leader_late = _late_sum(late, self.leader_late, e0 * e0)
        if not commanded.size:
            return
        first = commanded & ~self.has_offset
        self.first_offset[:, first] = offset_world[:, first]
        self.has_offset |= commanded
        gap = pose[:, :1, :2] - pose[:, 1:, :2]  # p_0 - p_i; the slot adds Delta_i
        if not self.has_offset.all():
            self.pending.append((k, gap, offset_world.copy(), self.has_offset.copy()))
            return
        self._flush()
        self._formation(gap + offset_world, late)

    def _flush(self) -> None:
        for k, gap, offsets, known in self.pending:
            self._formation(gap + np.where(known[:, None], offsets, self.first_offset),
                            k >= self.late_tick)
        self.pending.clear()

    def _formation(self, slot_error: FloatArray, late: Any) -> None:
        e = metrics.position_error(slot_error, 0.0)
        self.formation += e * e
        self.formation_late = _late_sum(late, self.formation_late, e * e)

    def carried(self) -> list[tuple[str, Any]]:
        """The sums a steady tick adds to, by name (what a compiled tick loads and stores)."""
        return [("m.leader", self.leader), ("m.leader_late", self.leader_late),
                ("m.formation", self.formation), ("m.formation_late", self.formation_late)]

    def rmse(self, ticks: int) -> dict[str, FloatArray]:
        self._flush()  # a follower that never commanded counts nowhere, as in the report
        counted = self.has_offset
        late = max(0, ticks - self.late_tick)
        runs = self.leader.shape[0]
        with np.errstate(invalid="ignore", divide="ignore"):
            return {
                "leader_rmse_m": np.sqrt(self.leader / ticks),
                "leader_rmse_after_10s_m": (np.sqrt(self.leader_late / late) if late
                                            else np.full(runs, np.nan)),
                "formation_rmse_m": np.sqrt(self.formation[:, counted].sum(axis=1)
                                            / (ticks * counted.sum())),
                "formation_rmse_after_10s_m": np.sqrt(self.formation_late[:, counted].sum(axis=1)
                                                      / (late * counted.sum())),
                "follower_rmse_m": np.where(counted, np.sqrt(self.formation / ticks), np.nan),
            }


@dataclass(frozen=True)
class TickInputs:
    """What tick k takes besides the state, the same in every run: the times it integrates
    between, R_r at t_k (its pose (3,), its pose half a period ahead for a leader with ZOH
    compensation, its velocities and v_r' as the node has them) and whether the tick counts in
    the "after 10 s" metrics. A runner that traces the tick passes symbols for them."""

    k: int
    t_prev_s: Any
    t_s: Any
    reference_pose: Any
    reference_ahead: Any  # None: the leader's law looks no further than t_k
    v_r: Any
    omega_r: Any
    v_r_dot: Any
    late: Any


@dataclass(frozen=True)
class TickContext:
    """What every tick of a batch reads and never changes: who is who (``layout``), the control
    period, the plants' longest substep, the runs' constant true slip (B, N, 2) (the fields of
    robots whose slip varies are the layout's), whether each robot adapts in each run (B, N),
    and whether the leader has a reference (without one it stands)."""

    layout: BatchLayout
    period_s: float
    substep_s: float
    slip: Any
    adaptive: Any
    has_reference: bool = True


def true_slip(ctx: TickContext, robots: NDArray[np.intp] | None) -> Any:
    """The slip field of ``robots`` (all: None) as the plants' integrator takes it:
    ``(t, x, y) -> (B, M, 2)`` true ratios, x and y (B, M)."""
    constant = ctx.slip if robots is None else ctx.slip[:, robots]
    where = list(range(constant.shape[1])) if robots is None else list(robots)
    varying = [(where.index(j), f) for j, f in ctx.layout.varying if j in where]
    if not varying:
        return lambda _t, _x, _y: constant

    def ratios(t: float, x: Any, y: Any) -> FloatArray:
        out = np.array(constant)
        for m, slip_field in varying:
            for b in range(out.shape[0]):
                out[b, m] = slip_field.ratios(t, float(x[b, m]), float(y[b, m]))
        return out

    return ratios


def tick(ctx: TickContext, state: BatchState, score: BatchMetrics, inputs: TickInputs,
         record: dict[str, FloatArray] | None = None) -> None:
    """The swarm's tick (the module docstring): plants, observers, controllers, metrics, on
    ``state`` and ``score``; with ``record``, the trajectories' row k as well."""
    lay, h, k = ctx.layout, ctx.period_s, inputs.k
    B, N = state.pose.shape[:2]
    # 1. plants to t
    if k > 0:
        _plants(ctx, state, inputs.t_prev_s, inputs.t_s)
    # 2. the leader's odometry at t; observers to t from what was stamped t - h (the ordered
    # observer: from its upstream sources' of t, depth by depth)
    previous_odom = state.leader_odom
    _remember_leader_odometry(state, h)
    if lay.followers:
        if lay.ordered:
            state.estimate, state.started = _observe_ordered(
                state, lay, inputs.t_s - inputs.t_prev_s, previous_odom)
        else:
            state.estimate, state.started = _observe(state, lay, inputs.t_s - inputs.t_prev_s,
                                                     previous_odom)
    if record is not None:
        _record(record, k, state)
    # 3. controllers (each first merges the neighbours' maps that are due)
    if state.maps is not None:
        _merge_maps(lay, state, float(inputs.t_s))
    wheels = robot_major((B, N, 2), like=state.pose)
    if ctx.has_reference:  # else the leader stands
        step = _command_leader(state, lay, inputs, h, ctx.adaptive[:, 0])
        wheels[:, 0] = plant_wheels(step.v_command, step.omega_command, lay.leader.geometry)
        if record is not None and step.law is not None:
            _lyapunov(ctx, state, inputs, step, record)
    commanded = np.flatnonzero(state.started)
    if commanded.size:
        _command_followers(state, lay, wheels, commanded, h, ctx.adaptive[:, 1:],
                           float(inputs.t_s) if state.maps is not None else 0.0)
    state.wheels = wheels
    if state.maps is not None:
        _publish_maps(lay, state, float(inputs.t_s),
                      np.concatenate([[ctx.has_reference], state.started]))
    if record is not None:
        record["offset_world"][:, k, 1:] = state.offset_world
        record["slip_estimate"][:, k] = state.mu_hat  # the estimates tick k commanded with
    score.add(k, state.pose, inputs.reference_pose, state.offset_world, state.started, inputs.late)


def _plants(ctx: TickContext, state: BatchState, t_prev: Any, t: Any) -> None:
    """Step 1: every plant from t_prev to t, robots of one geometry together."""
    plants = ctx.layout.plants
    if len(plants) == 1:
        state.pose, v, w = integrate_pose(state.pose, state.twist[..., 0], state.twist[..., 1],
                                          state.wheels, true_slip(ctx, None), plants[0][1],
                                          t_prev, t, ctx.substep_s)
        state.twist = stack_last(v, w)
        return
    pose, twist = _copy(state.pose), _copy(state.twist)
    for robots, geometry in plants:
        p, v, w = integrate_pose(state.pose[:, robots], state.twist[:, robots, 0],
                                 state.twist[:, robots, 1], state.wheels[:, robots],
                                 true_slip(ctx, robots), geometry, t_prev, t, ctx.substep_s)
        pose[:, robots], twist[:, robots] = p, stack_last(v, w)
    state.pose, state.twist = pose, twist


def _observe(state: BatchState, lay: BatchLayout, h: float, leader_odom: EstimateArrays | None
             ) -> tuple[EstimateArrays, BoolArray]:
    """Step 2 for every follower: the estimates at t and who has one. A follower hears each
    in-neighbour that had an estimate at t - h and, if pinned, the leader's odometry of t - h."""
    est, started = state.estimate, state.started
    available = np.concatenate([[leader_odom is not None], started])  # per node, at t - h
    weights = lay.weights * available[lay.sources]
    heard = weights.sum(axis=1) > 0.0
    running = np.flatnonzero(started)
    starting = np.flatnonzero(~started & heard)
    if not running.size and not starting.size:
        return est, started
    F = est.v.shape[1]
    src = _node_states(est, leader_odom)
    later = observer.carry(src, h)  # every source carried to t once, for all who hear it
    new = EstimateArrays(*(_copy(a) for a in est)) if starting.size else est
    for members, first in lay.observers if running.size else ():
        cols = _among(members, running, F)
        if cols is None:
            continue
        everyone = isinstance(cols, slice)
        own = est if everyone else _take(est, cols)
        gains = first.observer_gains
        assert gains is not None
        if first.observer_mode is ObserverMode.DELAY_AWARE:
            stepped = observer.observer_update(own, weights[cols], _gather(src, lay.sources[cols]),
                                      _gather(later, lay.sources[cols]), gains, h)
        else:
            stepped = observer.printed_update(own, weights[cols], _gather(src, lay.sources[cols]), gains, h)
        if everyone:
            new = stepped
        else:
            _put(new, cols, stepped)
    if starting.size:
        w = weights[starting]
        heard_now = _gather(later, lay.sources[starting])
        around = heard_now.pose[:, np.arange(starting.size), np.argmax(w > 0.0, axis=1)]  # the first heard
        _put(new, starting, observer.initial_update(w, heard_now, around))
    return new, started | heard


def _node_states(est: EstimateArrays, leader: EstimateArrays | None) -> EstimateArrays:
    """(B, 1 + F, ...) every node's state: the leader's (zeros when None), then the followers'."""
    B, F = est.v.shape
    src = EstimateArrays(robot_major((B, F + 1, 3), like=est.v), robot_major((B, F + 1, 3), like=est.v),
                         *(robot_major((B, F + 1), like=est.v) for _ in range(4)))
    for node, mine in zip(src, est, strict=True):
        node[:, 1:] = mine
    if leader is not None:
        for node, lead in zip(src, leader, strict=True):
            node[:, 0] = lead
    return src


def _observe_ordered(state: BatchState, lay: BatchLayout, h: float,
                     leader_then: EstimateArrays | None) -> tuple[EstimateArrays, BoolArray]:
    """Step 2 in the ordered mode (:class:`formation_core.observer.ObserverMode`): followers
    depth by depth, each from its upstream sources at t - h (``now``) and at t (``later``: the
    leader's odometry of t, the estimates of t of followers nearer the leader).

    As the nodes do it: a source's sample of t is used where that source spoke at t - h (the
    leader: it had an odometry then; a follower's observer publishes from its first tick on), so
    nothing is used at the first tick, and every follower starts at the second from what its
    upstream sources have at that tick. Upstream sources are then always alive here, so the
    delay-aware fallback of :func:`formation_core.observer.ordered_weights` never applies."""
    est, started = state.estimate, state.started
    if leader_then is None:  # the first tick: nobody spoke before it
        return est, started
    assert lay.upstream is not None and state.leader_odom is not None
    now = _node_states(est, leader_then)
    later = _node_states(est, state.leader_odom)
    new = EstimateArrays(*(_copy(a) for a in est))
    has = np.concatenate([[True], started])  # who has a state at t (so far)
    gains = lay.observers[0][1].observer_gains
    assert gains is not None
    for members in lay.levels:
        alive = lay.upstream[members] & has[lay.sources[members]]
        w = observer.ordered_weights(lay.weights[members], lay.upstream[members], alive)
        heard = (w > 0.0).any(axis=1)
        running = members[started[members] & heard]
        starting = members[~started[members] & heard]
        if running.size:
            wr = w[np.searchsorted(members, running)]
            stepped = observer.ordered_update(
                _take(est, running), wr, _gather(now, lay.sources[running]),
                _gather(later, lay.sources[running]), gains, h)
            _put(new, running, stepped)
        if starting.size:
            ws = w[np.searchsorted(members, starting)]
            heard_now = _gather(later, lay.sources[starting])
            around = heard_now.pose[:, np.arange(starting.size), np.argmax(ws > 0.0, axis=1)]
            _put(new, starting, observer.initial_update(ws, heard_now, around))
        done = members[heard]
        for node, mine in zip(later, new, strict=True):
            node[:, 1 + done] = mine[:, done]
        has[1 + done] = True
    return new, has[1:].copy()


def _remember_leader_odometry(state: BatchState, h: float) -> None:
    """The leader's odometry at t in estimate form, as pinned observers hear it next tick (its
    acceleration is the difference of its last two twists)."""
    lv, lw = state.twist[:, 0, 0], state.twist[:, 0, 1]
    if state.leader_twist is None:
        rates = (np.zeros_like(lv), np.zeros_like(lw))
    else:
        rates = ((lv - state.leader_twist[:, 0]) / h, (lw - state.leader_twist[:, 1]) / h)
    state.leader_odom = observer.leader_state(state.pose[:, 0], lv, lw, *rates)
    state.leader_twist = state.twist[:, 0].copy()


def _record(rec: dict[str, FloatArray], k: int, state: BatchState) -> None:
    rec["pose"][:, k], rec["twist"][:, k] = state.pose, state.twist
    cols = np.flatnonzero(state.started)
    e = state.estimate
    rec["estimate"][:, k, cols + 1] = np.concatenate(
        [e.pose, e.v[..., None], e.omega[..., None]], axis=-1)[:, cols]


def _command_leader(state: BatchState, lay: BatchLayout, inputs: TickInputs, h: float,
                    adaptive: Any) -> ControllerStep:
    """The leader's step at tick k; adapts its slip estimate from its second command."""
    leader, first = lay.leader, inputs.k == 0
    gains = leader.leader_gains
    assert gains is not None
    # a mode and its fixed variant share the law; fixed runs just do not adapt (and believe mu = 1)
    step = leader_step(
        state.mu_hat[:, 0], state.pose[:, 0], state.twist[:, 0, 0], state.twist[:, 0, 1],
        inputs.reference_pose, inputs.v_r, inputs.omega_r, inputs.v_r_dot, gains=gains,
        mode=lay.leader_law, geometry=leader.geometry,
        horizon_s=0.5 * h if leader.zoh_compensation and not first else 0.0,
        dt_s=0.0 if first else h, adapt=adaptive, reference_ahead=inputs.reference_ahead,
        identify=leader.identifier, evidence=_evidence_of(state.evidence, 0),
        slip_map=None if state.maps is None else _map_inputs(
            lay, state, 0, float(inputs.t_s), 0.0 if first else 0.5 * h))
    state.mu_hat[:, 0] = step.next_slip_estimate
    _put_evidence(state.evidence, 0, step.evidence)
    _put_map(state, 0, step.slip_map)
    return step


def _command_followers(state: BatchState, lay: BatchLayout, wheels: FloatArray, commanded: NDArray[np.intp],
                       h: float, adaptive: BoolArray, t_s: float = 0.0) -> None:
    """Wheel commands of the followers that have an estimate, group by group; each adapts its
    slip estimate from its second command on."""
    for members, first in lay.controllers:
        cols = _among(members, commanded, len(lay.followers))
        if cols is None:
            continue
        which = commanded if isinstance(cols, slice) else cols
        gains, frame = first.follower_gains, first.offset_frame
        assert gains is not None
        e = state.estimate if isinstance(cols, slice) else _take(state.estimate, cols)
        tx, ty, tth, tv, tw, ox, oy = target_of(
            e.pose[..., 0], e.pose[..., 1], e.pose[..., 2], e.v, e.omega, e.v_rate, e.omega_rate,
            lay.offsets[cols, 0], lay.offsets[cols, 1], frame)
        state.offset_world[:, cols] = stack_last(ox, oy)
        twist = state.twist[:, 1:][:, cols]
        stepped = state.stepped[which]  # from a follower's second command: ahead, and adapting
        step = follower_step(
            state.mu_hat[:, 1:][:, cols], state.pose[:, 1:][:, cols], twist[..., 0], twist[..., 1],
            stack_last(tx, ty, tth), tv, tw, gains=gains, mode=FollowerMode.ADAPTIVE,
            geometry=first.geometry, horizon_s=np.where(stepped & first.zoh_compensation, 0.5 * h, 0.0),
            dt_s=h, adapt=adaptive[:, cols] & stepped, max_error_m=first.adaptation_max_error_m,
            identify=first.identifier, evidence=_evidence_of(state.evidence, 1 + which),
            slip_map=_map_inputs(lay, state, 1 + which, t_s,
                                 np.where(stepped, 0.5 * h, 0.0)))
        wheels[:, 1:][:, cols] = plant_wheels(step.v_command, step.omega_command, first.geometry)
        state.mu_hat[:, 1:][:, cols] = step.next_slip_estimate
        _put_evidence(state.evidence, 1 + which, step.evidence)
        _put_map(state, 1 + which, step.slip_map)
    state.stepped[commanded] = True


def _lyapunov(ctx: TickContext, state: BatchState, inputs: TickInputs, step: ControllerStep,
              record: dict[str, FloatArray]) -> None:
    """The leader's V2 (with its true slip) and dV1/dt at tick k, as recorded."""
    lay, k = ctx.layout, inputs.k
    gains = lay.leader.leader_gains
    assert gains is not None and step.law is not None
    kappa = lateral_weight(inputs.v_r, inputs.v_r_dot, gains, lay.leader_law)[0]
    x, y = state.pose[:, :1, 0], state.pose[:, :1, 1]
    mu_true = true_slip(ctx, np.array([0], dtype=np.intp))(inputs.t_s, x, y)[:, 0]
    record["lyapunov_v2"][:, k] = lyapunov_v2(step.error, kappa, step.slip_estimate, mu_true,
                                              gains.adaptation_gain)
    record["lyapunov_v1_rate"][:, k] = step.law.lyapunov_v1_rate


def _among(members: NDArray[np.intp], chosen: NDArray[np.intp], everyone: int) -> Any:
    """The columns of a group's ``members`` among ``chosen`` (sorted indices of ``everyone``
    followers): a slice of all when the group is everyone and all are chosen (no copies then);
    None when none of the group is chosen."""
    if members.size == everyone:
        return slice(None) if chosen.size == everyone else chosen
    cols = np.intersect1d(members, chosen, assume_unique=True)
    return cols if cols.size else None


def _take(e: EstimateArrays, cols: Any) -> EstimateArrays:
    """Followers ``cols`` of (B, F, ...) estimates."""
    return EstimateArrays(*(a[:, cols] for a in e))


def _put(e: EstimateArrays, cols: Any, new: EstimateArrays) -> None:
    for a, b in zip(e, new, strict=True):
        a[:, cols] = b


def robot_major(shape: tuple[int, ...], like: Any = None) -> FloatArray:
    """Zeros of logical shape (B, N, ...) stored component by component, robot by robot, with the
    runs fastest: every (B, N) slice is contiguous as (N, B), so gathering robots copies rows.
    ``like``: an array whose kind the zeros take (a traced one, say; default float64)."""
    b, n, *rest = shape
    store = (*rest[::-1], n, b)
    zeros = np.zeros(store) if like is None else np.zeros_like(like, shape=store, order="C")
    return zeros.transpose(*range(len(shape) - 1, -1, -1))


def _gather(src: EstimateArrays, sources: NDArray[np.intp]) -> EstimateArrays:
    """(B, N, ...) node states -> (B, F, S, ...) the sources of every follower, stored robot-major
    like :func:`_robot_major` (with the source axis outside the followers')."""
    width, f = sources.shape[1], sources.shape[0]

    def take(a: FloatArray) -> FloatArray:
        columns = [a] if a.ndim == 2 else [a[..., c] for c in range(a.shape[-1])]
        out = np.empty_like(a, shape=(len(columns), width, f, a.shape[0]), order="C")
        for c, column in enumerate(columns):
            rows = column.T  # (N, B), contiguous for robot-major storage
            for s in range(width):
                np.take(rows, sources[:, s], axis=0, out=out[c, s])
        return out[0].transpose(2, 1, 0) if a.ndim == 2 else out.transpose(3, 2, 1, 0)

    return EstimateArrays(*(take(a) for a in src))


def _evidence_of(evidence: SlipEvidence | None, robots: Any) -> SlipEvidence | None:
    """The identifier evidence of robots ``robots`` (an index or indices of the robot axis)."""
    if evidence is None:
        return None
    return SlipEvidence(*(a[:, robots] for a in evidence))


def _put_evidence(evidence: SlipEvidence | None, robots: Any, new: SlipEvidence | None) -> None:
    if evidence is not None and new is not None:
        for a, b in zip(evidence, new, strict=True):
            a[:, robots] = b


def _map_inputs(lay: BatchLayout, state: BatchState, robots: Any, t_s: float, lead_s: Any
                ) -> MapInputs | None:
    """The slip map's inputs of ``robots`` (an index or indices of the robot axis)."""
    if state.maps is None or lay.slip_map is None:
        return None
    return MapInputs(_map_state(state.maps, robots), lay.slip_map, t_s, lead_s,
                     _slip_bounds(lay, robots))


def _slip_bounds(lay: BatchLayout, robots: Any) -> tuple[float, float]:
    """The slip bounds of ``robots`` (stepped together: their gains are one group's)."""
    first = int(np.ravel(robots)[0])
    robot = lay.robots[first]
    gains = robot.leader_gains if first == 0 else robot.follower_gains
    assert gains is not None
    return gains.slip_bounds


def _map_state(maps: MapState, robots: Any) -> MapState:
    m, v = maps
    return MapState(SlipMap(*(a[:, robots] for a in m)),
                    v._replace(**{f: getattr(v, f)[:, robots] for f in v._fields if f != "prior"},
                               prior=SlipMap(*(a[:, robots] for a in v.prior))))


def _put_map(state: BatchState, robots: Any, new: MapState | None) -> None:
    if state.maps is None or new is None:
        return
    for a, b in zip(state.maps.map, new.map, strict=True):
        a[:, robots] = b
    old, visit = state.maps.visit, new.visit
    for f in visit._fields:
        if f == "prior":
            for a, b in zip(old.prior, visit.prior, strict=True):
                a[:, robots] = b
        else:
            getattr(old, f)[:, robots] = getattr(visit, f)


def _merge_maps(lay: BatchLayout, state: BatchState, t_s: float) -> None:
    """Every robot merges each in-neighbour's last published map once it is due (its stamp plus
    the grid's latency), in edge order, as a node merges what it has heard before its step."""
    grid = lay.slip_map
    assert grid is not None and state.maps is not None and state.published is not None
    assert state.published_s is not None and state.merged_s is not None
    for i, sources in enumerate(lay.map_sources):
        for j in sources:
            stamp = state.published_s[j]
            if stamp > state.merged_s[i, j] and slipmap.due(stamp, t_s, grid):
                theirs = SlipMap(*(a[:, j] for a in state.published))
                _put_map(state, i, slipmap.merge_into(_map_state(state.maps, i), theirs, t_s,
                                                      grid.drift_per_s))
                state.merged_s[i, j] = stamp


def _publish_maps(lay: BatchLayout, state: BatchState, t_s: float, stepped: Any) -> None:
    """Every robot that stepped publishes its map at its first step of each map period."""
    grid = lay.slip_map
    assert grid is not None and state.maps is not None and state.published is not None
    assert state.published_s is not None
    for j in np.flatnonzero(stepped):
        if slipmap.publishes(state.published_s[j], t_s, grid):
            _put_map(state, j, slipmap.settle(_map_state(state.maps, j), t_s, grid,
                                              bounds=_slip_bounds(lay, j)))
            for a, b in zip(state.published, state.maps.map, strict=True):
                a[:, j] = b[:, j]
            state.published_s[j] = t_s


def _copy(a: FloatArray) -> FloatArray:
    out = robot_major(a.shape, like=a)
    out[...] = a
    return out
