"""The swarm tick, over a batch axis: one scenario run B times in lockstep.

This is the swarm's one tick (the numpy model, :func:`formation_core.swarm_model.simulate_swarm`,
is it for a batch of one; the compiled engine, :mod:`batch_engine`, traces the same step
functions for its steady ticks). One scenario (a :class:`~formation_core.scenario.SwarmConfig`:
who hears whom, the gains, the reference) is run B times, every run with its own true slip per
robot and wheel, its own initial poses and its own mode per robot (adapting or not). Arrays are
``(B, N, ...)`` with the robots in the model's order (leader first). Every robot's step is the
nodes' own (:mod:`formation_core.steps`), on arrays over the runs; robots whose parameters are
the same (gains, geometry, modes) are stepped together, so a swarm of one kind is stepped as one
array. One tick of period h at t_k = k h, with exactly the timing of the ROS graph:

1. every plant integrates [t_{k-1}, t_k] under its held wheel command and reports odometry at
   t_k (pose, and the twist of that last interval); the reference robot, the same in every run,
   is integrated once for all;
2. every observer that has started steps to t_k from what was stamped t_{k-1} (neighbours'
   estimates, the leader's odometry if pinned; the leader's acceleration is the difference of
   its last two); one that has heard nothing yet waits, and starts from the mean of what it
   hears. Who hears whom at which tick depends only on the topology, so it is the same in every
   run;
3. every controller answers odometry(t_k) with a command held over [t_k, t_{k+1}], evaluated half
   a period ahead with ZOH compensation (not on its first command, whose period it cannot know
   yet), and from its second command on updates its slip estimate with the period that ended.

The plant moves along one exact arc per control period where its slip is constant (the sim
node's ``plant_substep_s`` pieces of that arc with ``exact_substeps=True``: only rounding
differs), and in ``plant_substep_s`` pieces, sampling the slip at each one's start as the sim
does, wherever a robot's slip varies (a ramp, patches: the same field in every run).

What the tick does not do that a node does: restart an observer whose estimate turned
non-finite (a node's observer does, :func:`formation_core.steps.observe`; here the estimate
stays non-finite, and so do the metrics of that run).

Per run it gives the metrics of SPEC 6 that ``swarm report`` computes from a bag: the leader's
tracking RMSE and the pooled formation RMSE of the followers (whole run and after 10 s), and the
RMSE of each follower; :func:`simulate_batch` accumulates them tick by tick, so a large batch needs
no memory for its trajectories unless it asks to record them.

:class:`BatchStepper` is that loop opened up, one tick per call, with what carries over from one
tick to the next in public types (:class:`BatchLayout`, :class:`BatchState`,
:class:`BatchMetrics`): a floor above this one may step some ticks itself on the same state.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core import metrics
from formation_core.adaptation import SlipEvidence
from formation_core.angles import stack_last
from formation_core.follower import FollowerMode, target_of
from formation_core.kinematics import ConstantSlip, SlipField, WheelGeometry, integrate_pose, plant_wheels
from formation_core.leader import LeaderMode, adapts, lateral_weight, lyapunov_v2
from formation_core.observer import (
    EstimateArrays,
    carry,
    initial_update,
    leader_state,
    observer_update,
    printed_update,
)
from formation_core.profiles import integrate_reference
from formation_core.scenario import RobotConfig, SwarmConfig
from formation_core.steps import ControllerStep, follower_step, leader_step
from formation_core.topology import Role

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

LATE_START_S = 10.0  # "after 10 s" metrics, as bringup_scripts.report


class BatchError(ValueError):
    """A scenario or per-run parameter the batch core cannot take; one line."""


@dataclass(frozen=True)
class BatchRuns:
    """B runs of one scenario.

    config: the scenario; every robot parameter not listed here is the config's.
    slip (B, N, 2): true slip ratios (left, right) of every robot in every run.
    adaptive (B, N) bool: whether every robot adapts its slip estimate in every run (the config's
    modes by default). A robot that does not adapt believes mu_hat = 1 (the ``fixed`` modes),
    except an ``open_loop`` leader, which keeps its initial estimate. The leader's law is the
    config's: the reversible law for ``adaptive`` and ``fixed``, the printed one for ``paper``
    and ``paper_fixed``, none for ``open_loop``.
    initial_pose (B, N, 3): x [m], y [m], theta [rad] of every robot in every run.
    Robots are in :attr:`names` order: the leader first, then the followers as in the config.
    A robot whose slip varies in the config (a ramp, patches) has that field in every run; its
    ``slip`` is then the field's value at t = 0 at its initial pose (:func:`nominal_slip`).
    """

    config: SwarmConfig
    slip: FloatArray
    adaptive: BoolArray
    initial_pose: FloatArray

    def __post_init__(self) -> None:
        b, n = self.runs, len(self.names)
        for name, shape in (("slip", (b, n, 2)), ("adaptive", (b, n)), ("initial_pose", (b, n, 3))):
            got = np.shape(getattr(self, name))
            if got != shape:
                raise BatchError(f"{name}: shape {got}, expected {shape} (runs, robots, ...)")
        if not (np.all(np.isfinite(self.slip)) and np.all(self.slip > 0.0)):
            raise BatchError("slip: every ratio must be finite and > 0")
        if not np.all(np.isfinite(self.initial_pose)):
            raise BatchError("initial_pose: every value must be finite")

    @property
    def runs(self) -> int:
        return int(np.shape(self.slip)[0])

    @property
    def names(self) -> list[str]:
        return [r.name for r in ordered_robots(self.config)]


@dataclass
class BatchResult:
    """Per-run metrics (arrays over runs) and, if recorded, the sampled runs.

    The recorded arrays are indexed [run, tick, robot, ...] like :class:`SwarmRun`'s
    [tick, robot, ...]: pose, twist, slip_estimate, estimate (NaN before an observer starts),
    offset_world (zero before a follower's first command).
    """

    names: list[str]
    time_s: FloatArray
    leader_rmse_m: FloatArray
    leader_rmse_after_10s_m: FloatArray
    formation_rmse_m: FloatArray
    formation_rmse_after_10s_m: FloatArray
    follower_rmse_m: FloatArray  # (B, F)
    slip_estimate_final: FloatArray  # (B, N, 2)
    robot_steps: int
    recorded: dict[str, FloatArray] = field(default_factory=dict)


def ordered_robots(config: SwarmConfig) -> list[RobotConfig]:
    """The model's robot order: the leader first, then the others in config order."""
    robots = list(config.robots)
    leaders = [k for k, r in enumerate(robots) if r.role is Role.LEADER]
    if len(leaders) != 1:
        raise BatchError(f"the scenario needs exactly one leader, got {len(leaders)}")
    robots.insert(0, robots.pop(leaders[0]))
    return robots


def runs_of(
    config: SwarmConfig,
    runs: int = 1,
    slip: ArrayLike | None = None,
    adaptive: ArrayLike | None = None,
    initial_pose: ArrayLike | None = None,
) -> BatchRuns:
    """B runs of ``config``: each per-run parameter broadcasts to its full shape (see
    :class:`BatchRuns`) and defaults to the config's value for every run."""
    robots = ordered_robots(config)
    if runs < 1:
        raise BatchError(f"runs must be >= 1, got {runs}")
    n = len(robots)

    def full(value: ArrayLike | None, default: ArrayLike, shape: tuple[int, ...], name: str,
             dtype: Any = float) -> Any:
        source = default if value is None else value
        try:
            return np.array(np.broadcast_to(np.asarray(source, dtype=dtype), shape))
        except ValueError:
            raise BatchError(f"{name}: shape {np.shape(source)} does not broadcast to {shape}") from None

    base_slip = [nominal_slip(r) for r in robots] if slip is None else []
    base_mode = [_adaptive_mode(r) for r in robots] if adaptive is None else []
    return BatchRuns(
        config,
        full(slip, base_slip, (runs, n, 2), "slip"),
        full(adaptive, base_mode, (runs, n), "adaptive", bool),
        full(initial_pose, [r.initial_pose for r in robots], (runs, n, 3), "initial_pose"),
    )


def monte_carlo(
    runs: BatchRuns,
    samples: int,
    seed: int,
    pose_sigma_m: float = 0.05,
    heading_sigma_rad: float = np.radians(5.0),
    slip_sigma: float = 0.02,
) -> BatchRuns:
    """``samples`` perturbed copies of every run (run-major: the copies of run 0 first).

    Every robot's initial position gets independent N(0, pose_sigma_m^2) noise per axis and its
    heading N(0, heading_sigma_rad^2); every true slip ratio is multiplied by 1 + N(0, slip_sigma^2)
    (kept >= 0.1). One seed gives the same perturbations every time.
    """
    if samples < 1:
        raise BatchError(f"samples must be >= 1, got {samples}")
    for name, value in (("pose_sigma_m", pose_sigma_m), ("heading_sigma_rad", heading_sigma_rad),
                        ("slip_sigma", slip_sigma)):
        if not (np.isfinite(value) and value >= 0.0):
            raise BatchError(f"{name} must be finite and >= 0, got {value!r}")
    rng = np.random.default_rng(seed)
    pose = np.repeat(runs.initial_pose, samples, axis=0)
    slip = np.repeat(runs.slip, samples, axis=0)
    pose[..., :2] += rng.normal(0.0, pose_sigma_m, pose[..., :2].shape)
    pose[..., 2] += rng.normal(0.0, heading_sigma_rad, pose[..., 2].shape)
    slip = np.maximum(slip * (1.0 + rng.normal(0.0, slip_sigma, slip.shape)), 0.1)
    return BatchRuns(runs.config, slip, np.repeat(runs.adaptive, samples, axis=0), pose)


def nominal_slip(r: RobotConfig) -> tuple[float, float]:
    """A robot's slip in :attr:`BatchRuns.slip`: its constant slip, or its field's value at t = 0
    at its initial pose (the field itself is what the batch integrates)."""
    left, right = r.slip.ratios(0.0, r.initial_pose[0], r.initial_pose[1])
    return float(left), float(right)


def _adaptive_mode(r: RobotConfig) -> bool:
    if r.role is Role.LEADER:
        return adapts(r.leader_mode)
    return r.follower_mode is FollowerMode.ADAPTIVE


def law_of(mode: LeaderMode) -> LeaderMode:
    """The law a leader mode runs, whether it adapts or not (:attr:`BatchRuns.adaptive` says)."""
    if mode in (LeaderMode.PAPER, LeaderMode.PAPER_FIXED):
        return LeaderMode.PAPER
    return LeaderMode.OPEN_LOOP if mode is LeaderMode.OPEN_LOOP else LeaderMode.ADAPTIVE


Group = tuple[NDArray[np.intp], RobotConfig]  # robots stepped together, and one of them

# what followers stepped together share: their controller's and their observer's parameters
CONTROLLER_KEYS = ("follower_gains", "geometry", "zoh_compensation", "offset_frame",
                   "adaptation_max_error_m", "identifier")
OBSERVER_KEYS = ("observer_gains", "delay_aware")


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

    def uniform(self) -> str:
        """Why the swarm is not of one kind (one geometry, one set of follower parameters,
        constant slip), or "" if it is: what the compiled kernel needs."""
        if self.varying:
            names = ", ".join([self.leader, *self.followers][j].name for j, _ in self.varying)
            return f"the slip of {names} varies (a ramp or patches)"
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
    return BatchLayout(leader, followers, sources, weights, offsets, law_of(leader.leader_mode),
                       _groups(followers, CONTROLLER_KEYS), _groups(followers, OBSERVER_KEYS),
                       plants, varying)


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


def _robot_major(shape: tuple[int, ...]) -> FloatArray:
    """Zeros of logical shape (B, N, ...) stored component by component, robot by robot, with the
    runs fastest: every (B, N) slice is contiguous as (N, B), so gathering robots copies rows."""
    b, n, *rest = shape
    return np.zeros((*rest[::-1], n, b)).transpose(*range(len(shape) - 1, -1, -1))


def _gather(src: EstimateArrays, sources: NDArray[np.intp]) -> EstimateArrays:
    """(B, N, ...) node states -> (B, F, S, ...) the sources of every follower, stored robot-major
    like :func:`_robot_major` (with the source axis outside the followers')."""
    width, f = sources.shape[1], sources.shape[0]

    def take(a: FloatArray) -> FloatArray:
        columns = [a] if a.ndim == 2 else [a[..., c] for c in range(a.shape[-1])]
        out = np.empty((len(columns), width, f, a.shape[0]))
        for c, column in enumerate(columns):
            rows = column.T  # (N, B), contiguous for robot-major storage
            for s in range(width):
                np.take(rows, sources[:, s], axis=0, out=out[c, s])
        return out[0].transpose(2, 1, 0) if a.ndim == 2 else out.transpose(3, 2, 1, 0)

    return EstimateArrays(*(take(a) for a in src))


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
        self.first_offset = _robot_major((runs, followers, 2))
        self.has_offset = np.zeros(followers, dtype=bool)
        # ticks before every follower has an offset: (k, p_0 - p_i, offsets, which are known)
        self.pending: list[tuple[int, FloatArray, FloatArray, BoolArray]] = []

    def add(self, k: int, pose: FloatArray, reference: FloatArray, offset_world: FloatArray,
            commanded: BoolArray) -> None:
        late = k >= self.late_tick
        e0 = metrics.position_error(pose[:, 0, :2], reference[:2])
        self.leader += e0 * e0
        if late:
            self.leader_late += e0 * e0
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

    def _formation(self, slot_error: FloatArray, late: bool) -> None:
        e = metrics.position_error(slot_error, 0.0)
        self.formation += e * e
        if late:
            self.formation_late += e * e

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


def simulate_batch(runs: BatchRuns, duration_s: float, record: bool = False,
                   exact_substeps: bool = False, late_start_s: float = LATE_START_S) -> BatchResult:
    """Run every run of ``runs`` for ``duration_s`` (timing: the module docstring), with numpy.

    ``record`` keeps every run's trajectories in :attr:`BatchResult.recorded`; ``exact_substeps``
    integrates each plant in ``plant_substep_s`` pieces as the model and the sim node do (the
    same arc, in more pieces: only rounding differs).
    """
    stepper = BatchStepper(runs, duration_s, record, exact_substeps, late_start_s)
    for k in range(stepper.ticks):
        stepper.step(k)
    return stepper.result()


class BatchStepper:
    """:func:`simulate_batch` one tick at a time: call :meth:`step` for k = 0, 1, ... in order,
    then :meth:`result`.

    What the ticks share and carry over is public: ``layout`` (:class:`BatchLayout`), ``state``
    (:class:`BatchState`), ``metrics`` (:class:`BatchMetrics`), ``slip`` (B, N, 2) robot-major,
    ``reference_pose`` (ticks, 3) and ``reference_velocity`` (ticks, 2) of R_r, the period
    ``period_s`` and the number of ``ticks`` (t = k * period_s, k < ticks). Whoever steps ticks
    on that state otherwise (from :meth:`steady` on, every tick is the same operations) leaves
    ``state`` and ``metrics`` as :meth:`step` would, and :meth:`result` reads them.
    """

    def __init__(self, runs: BatchRuns, duration_s: float, record: bool = False,
                 exact_substeps: bool = False, late_start_s: float = LATE_START_S) -> None:
        if not (np.isfinite(duration_s) and duration_s >= 0.0):
            raise BatchError(f"duration_s must be finite and >= 0, got {duration_s!r}")
        config = runs.config
        self.runs = runs
        self.layout = layout(config)
        self.period_s = 1.0 / config.rate_hz
        self.ticks = int(round(duration_s * config.rate_hz)) + 1
        B, F = runs.runs, len(self.layout.followers)
        N = F + 1
        self.record = record
        varying = self.layout.varying
        for j, _ in varying:
            robot = [self.layout.leader, *self.layout.followers][j]
            if not np.all(runs.slip[:, j] == nominal_slip(robot)):
                raise BatchError(f"{robot.name}: its slip varies (a ramp or patches), the same in "
                                 "every run: per-run slip is for constant slip only")
        # varying slip is sampled as the sim samples it, at the start of each substep
        self.substep_s = config.plant_substep_s if exact_substeps or varying else self.period_s
        self.reference_pose, self.reference_velocity = _reference(config, self.ticks)
        self.slip = _robot_major((B, N, 2))
        self.slip[...] = runs.slip
        self.state = _initial_state(runs, self.layout)
        self.metrics = BatchMetrics(B, F, int(np.ceil(late_start_s * config.rate_hz - 1e-9)))
        n = self.ticks
        self.recorded: dict[str, FloatArray] = {}
        if record:
            self.recorded = {
                "pose": np.empty((B, n, N, 3)), "twist": np.empty((B, n, N, 2)),
                "slip_estimate": np.empty((B, n, N, 2)), "estimate": np.full((B, n, N, 5), np.nan),
                "offset_world": np.zeros((B, n, N, 2)), "reference_pose": self.reference_pose,
                "reference_velocity": self.reference_velocity,
                "lyapunov_v2": np.full((B, n), np.nan), "lyapunov_v1_rate": np.full((B, n), np.nan)}

    def true_slip(self, robots: NDArray[np.intp] | None) -> Any:
        """The slip field of ``robots`` (all: None) as the plants' integrator takes it:
        ``(t, x, y) -> (B, M, 2)`` true ratios, x and y (B, M)."""
        constant = self.slip if robots is None else self.slip[:, robots]
        where = list(range(constant.shape[1])) if robots is None else list(robots)
        varying = [(where.index(j), f) for j, f in self.layout.varying if j in where]
        if not varying:
            return lambda _t, _x, _y: constant

        def ratios(t: float, x: Any, y: Any) -> FloatArray:
            out = np.array(constant)
            for m, slip_field in varying:
                for b in range(out.shape[0]):
                    out[b, m] = slip_field.ratios(t, float(x[b, m]), float(y[b, m]))
            return out

        return ratios

    def _plants(self, t_prev: float, t: float) -> None:
        """Step 1: every plant from t_prev to t, robots of one geometry together."""
        state = self.state
        if len(self.layout.plants) == 1:
            state.pose, v, w = integrate_pose(state.pose, state.twist[..., 0], state.twist[..., 1],
                                              state.wheels, self.true_slip(None),
                                              self.layout.plants[0][1], t_prev, t, self.substep_s)
            state.twist = stack_last(v, w)
            return
        pose, twist = _copy(state.pose), _copy(state.twist)
        for robots, geometry in self.layout.plants:
            p, v, w = integrate_pose(state.pose[:, robots], state.twist[:, robots, 0],
                                     state.twist[:, robots, 1], state.wheels[:, robots],
                                     self.true_slip(robots), geometry, t_prev, t, self.substep_s)
            pose[:, robots], twist[:, robots] = p, stack_last(v, w)
        state.pose, state.twist = pose, twist

    def step(self, k: int) -> None:
        """Tick k: plants, observers, controllers, metrics."""
        state, lay, h, rec = self.state, self.layout, self.period_s, self.recorded
        adaptive = self.runs.adaptive
        B, N = self.slip.shape[:2]
        t, t_prev = k * h, (k - 1) * h
        # 1. plants to t
        if k > 0:
            self._plants(t_prev, t)
        # 2. observers to t from what was stamped t - h, then the leader's odometry at t
        if lay.followers:
            state.estimate, now_started = _observe(state, lay, t - t_prev)
        else:
            now_started = state.started
        state.started = now_started
        _remember_leader_odometry(state, h)
        if self.record:
            _record(rec, k, state)
        # 3. controllers
        wheels = _robot_major((B, N, 2))
        if self.runs.config.reference_profile is not None:  # else the leader stands
            step = _command_leader(state, lay, self.reference_pose[k], self.reference_velocity,
                                   k, h, adaptive[:, 0])
            wheels[:, 0] = plant_wheels(step.v_command, step.omega_command, lay.leader.geometry)
            if self.record and step.law is not None:
                self._lyapunov(k, step)
        commanded = np.flatnonzero(state.started)
        if commanded.size:
            _command_followers(state, lay, wheels, commanded, h, adaptive[:, 1:])
        state.wheels = wheels
        if self.record:
            rec["offset_world"][:, k, 1:] = state.offset_world
            rec["slip_estimate"][:, k] = state.mu_hat  # the estimates tick k commanded with
        self.metrics.add(k, state.pose, self.reference_pose[k], state.offset_world, state.started)

    def _lyapunov(self, k: int, step: ControllerStep) -> None:
        """The leader's V2 (with its true slip) and dV1/dt at tick k, as recorded."""
        lay, t = self.layout, k * self.period_s
        gains = lay.leader.leader_gains
        assert gains is not None and step.law is not None
        v_r = self.reference_velocity[k, 0]
        v_r_dot = 0.0 if k == 0 else (v_r - self.reference_velocity[k - 1, 0]) / self.period_s
        kappa = lateral_weight(v_r, v_r_dot, gains, lay.leader_law)[0]
        x, y = self.state.pose[:, :1, 0], self.state.pose[:, :1, 1]
        mu_true = self.true_slip(np.array([0], dtype=np.intp))(t, x, y)[:, 0]
        self.recorded["lyapunov_v2"][:, k] = lyapunov_v2(step.error, kappa, step.slip_estimate,
                                                         mu_true, gains.adaptation_gain)
        self.recorded["lyapunov_v1_rate"][:, k] = step.law.lyapunov_v1_rate

    def steady(self, k: int) -> bool:
        """Whether tick k and every later one perform the same operations: every observer runs,
        every follower has commanded, the leader's last odometry is known, and so is every
        follower's first offset in the report."""
        state, score = self.state, self.metrics
        return (k > 0 and bool(state.started.all()) and bool(state.stepped.all())
                and state.leader_odom is not None and state.leader_twist is not None
                and bool(score.has_offset.all()) and not score.pending)

    def result(self) -> BatchResult:
        """The metrics of every run (and its trajectories, if recorded) after the last tick."""
        lay, n = self.layout, self.ticks
        B, N = self.slip.shape[:2]
        return BatchResult(
            names=[r.name for r in [lay.leader, *lay.followers]],
            time_s=np.arange(n, dtype=float) * self.period_s, **self.metrics.rmse(n),
            slip_estimate_final=np.array(self.state.mu_hat), robot_steps=B * N * max(0, n - 1),
            recorded=self.recorded,
        )


def _reference(config: SwarmConfig, n: int) -> tuple[FloatArray, FloatArray]:
    """Pose and (v_r, omega_r) of R_r at every tick: the same in every run, integrated once, as
    the model integrates it."""
    profile = config.reference_profile
    h = 1.0 / config.rate_hz
    pose = np.empty((n, 3))
    velocity = np.zeros((n, 2))
    current = np.asarray(config.reference_pose, dtype=float)
    if profile is None:  # no reference: R_r stands where it starts
        pose[:] = current
        return pose, velocity
    for k in range(n):
        t = k * h
        if k > 0:
            current = integrate_reference(current, profile, t - h, t)
        pose[k] = current
        velocity[k] = profile.evaluate(t)[:2]
    return pose, velocity


def _initial_state(runs: BatchRuns, lay: BatchLayout) -> BatchState:
    B, F = runs.runs, len(lay.followers)
    N = F + 1
    pose = _robot_major((B, N, 3))
    pose[...] = runs.initial_pose
    mu_hat = _robot_major((B, N, 2))
    for k, r in enumerate([lay.leader, *lay.followers]):  # fixed modes believe mu = 1
        keeps = k == 0 and lay.leader_law is LeaderMode.OPEN_LOOP  # its initial estimate
        mu_hat[:, k] = np.where(runs.adaptive[:, k] | keeps, r.initial_slip_estimate, 1.0)[:, None]
    estimate = EstimateArrays(_robot_major((B, F, 3)), _robot_major((B, F, 3)),
                              *(_robot_major((B, F)) for _ in range(4)))
    identifying = lay.leader.identifier is not None or any(
        r.identifier is not None for r in lay.followers)
    evidence = (SlipEvidence(_robot_major((B, N, 2)), _robot_major((B, N, 2)), _copy(pose),
                             _robot_major((B, N, 2))) if identifying else None)
    return BatchState(pose, _robot_major((B, N, 2)), _robot_major((B, N, 2)), mu_hat, estimate,
                      np.zeros(F, dtype=bool), np.zeros(F, dtype=bool), _robot_major((B, F, 2)),
                      evidence=evidence)


def _remember_leader_odometry(state: BatchState, h: float) -> None:
    """The leader's odometry at t in estimate form, as pinned observers hear it next tick (its
    acceleration is the difference of its last two twists)."""
    lv, lw = state.twist[:, 0, 0], state.twist[:, 0, 1]
    if state.leader_twist is None:
        rates = (np.zeros_like(lv), np.zeros_like(lw))
    else:
        rates = ((lv - state.leader_twist[:, 0]) / h, (lw - state.leader_twist[:, 1]) / h)
    state.leader_odom = leader_state(state.pose[:, 0], lv, lw, *rates)
    state.leader_twist = np.array(state.twist[:, 0])


def _record(rec: dict[str, FloatArray], k: int, state: BatchState) -> None:
    rec["pose"][:, k], rec["twist"][:, k] = state.pose, state.twist
    cols = np.flatnonzero(state.started)
    e = state.estimate
    rec["estimate"][:, k, cols + 1] = np.concatenate(
        [e.pose, e.v[..., None], e.omega[..., None]], axis=-1)[:, cols]


def _command_leader(state: BatchState, lay: BatchLayout, pose_ref: FloatArray, ref_vel: FloatArray,
                    k: int, h: float, adaptive: BoolArray) -> ControllerStep:
    """The leader's step at tick k; adapts its slip estimate from its second command."""
    leader = lay.leader
    gains = leader.leader_gains
    assert gains is not None
    v_r, w_r = ref_vel[k]
    # as the node: v_r' is the backward difference of the last two reference samples
    v_r_dot = 0.0 if k == 0 else (v_r - ref_vel[k - 1, 0]) / h
    # a mode and its fixed variant share the law; fixed runs just do not adapt (and believe mu = 1)
    step = leader_step(
        state.mu_hat[:, 0], state.pose[:, 0], state.twist[:, 0, 0], state.twist[:, 0, 1], pose_ref,
        v_r, w_r, v_r_dot, gains=gains, mode=lay.leader_law, geometry=leader.geometry,
        horizon_s=0.5 * h if leader.zoh_compensation and k > 0 else 0.0,
        dt_s=h if k > 0 else 0.0, adapt=adaptive, identify=leader.identifier,
        evidence=_evidence_of(state.evidence, 0))
    state.mu_hat[:, 0] = step.next_slip_estimate
    _put_evidence(state.evidence, 0, step.evidence)
    return step


def _command_followers(state: BatchState, lay: BatchLayout, wheels: FloatArray, commanded: NDArray[np.intp],
                       h: float, adaptive: BoolArray) -> None:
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
            identify=first.identifier, evidence=_evidence_of(state.evidence, 1 + which))
        wheels[:, 1:][:, cols] = plant_wheels(step.v_command, step.omega_command, first.geometry)
        state.mu_hat[:, 1:][:, cols] = step.next_slip_estimate
        _put_evidence(state.evidence, 1 + which, step.evidence)
    state.stepped[commanded] = True


def _evidence_of(evidence: SlipEvidence | None, robots: Any) -> SlipEvidence | None:
    """The identifier evidence of robots ``robots`` (an index or indices of the robot axis)."""
    if evidence is None:
        return None
    return SlipEvidence(*(a[:, robots] for a in evidence))


def _put_evidence(evidence: SlipEvidence | None, robots: Any, new: SlipEvidence | None) -> None:
    if evidence is not None and new is not None:
        for a, b in zip(evidence, new, strict=True):
            a[:, robots] = b


def _copy(a: FloatArray) -> FloatArray:
    out = _robot_major(a.shape)
    out[...] = a
    return out


def _observe(state: BatchState, lay: BatchLayout, h: float) -> tuple[EstimateArrays, BoolArray]:
    """Step 2 for every follower: the estimates at t and who has one. A follower hears each
    in-neighbour that had an estimate at t - h and, if pinned, the leader's odometry of t - h."""
    est, started = state.estimate, state.started
    available = np.concatenate([[state.leader_odom is not None], started])  # per node, at t - h
    weights = lay.weights * available[lay.sources]
    heard = weights.sum(axis=1) > 0.0
    running = np.flatnonzero(started)
    starting = np.flatnonzero(~started & heard)
    if not running.size and not starting.size:
        return est, started
    B, F = est.v.shape
    src = EstimateArrays(_robot_major((B, F + 1, 3)), _robot_major((B, F + 1, 3)),
                         *(_robot_major((B, F + 1)) for _ in range(4)))
    for node, mine in zip(src, est, strict=True):
        node[:, 1:] = mine
    if state.leader_odom is not None:
        for node, lead in zip(src, state.leader_odom, strict=True):
            node[:, 0] = lead
    later = carry(src, h)  # every source carried to t once, for all who hear it
    new = EstimateArrays(*(_copy(a) for a in est)) if starting.size else est
    for members, first in lay.observers if running.size else ():
        cols = _among(members, running, F)
        if cols is None:
            continue
        everyone = isinstance(cols, slice)
        own = est if everyone else _take(est, cols)
        gains = first.observer_gains
        assert gains is not None
        if first.delay_aware:
            stepped = observer_update(own, weights[cols], _gather(src, lay.sources[cols]),
                                      _gather(later, lay.sources[cols]), gains, h)
        else:
            stepped = printed_update(own, weights[cols], _gather(src, lay.sources[cols]), gains, h)
        if everyone:
            new = stepped
        else:
            _put(new, cols, stepped)
    if starting.size:
        w = weights[starting]
        heard_now = _gather(later, lay.sources[starting])
        around = heard_now.pose[:, np.arange(starting.size), np.argmax(w > 0.0, axis=1)]  # the first heard
        _put(new, starting, initial_update(w, heard_now, around))
    return new, started | heard
