"""The swarm model stepped for many runs at once: a batch axis over :mod:`swarm_model`.

One scenario (a :class:`~formation_core.swarm_model.SwarmConfig`: who hears whom, the gains, the
reference) is run B times in lockstep, every run with its own true slip per robot and wheel, its
own initial poses and its own mode per robot (adaptive or fixed). Arrays are ``(B, N, ...)`` with
the robots in the model's order (leader first). The laws are the very functions the nodes call
(:mod:`formation_core.kinematics`, :mod:`~formation_core.leader`, :mod:`~formation_core.observer`,
:mod:`~formation_core.follower`), which broadcast over leading dimensions; the timing is the
model's (its module docstring), tick by tick:

1. every plant integrates [t_{k-1}, t_k] under its held wheel command; the reference robot, the
   same in every run, is integrated once for all;
2. every observer that has started steps to t_k from what was stamped t_{k-1}; one that has not
   starts from the mean of what it hears. Who hears whom at which tick depends only on the
   topology, so it is the same in every run;
3. every controller answers with a command held over [t_k, t_{k+1}] (half a period ahead with ZOH
   compensation, from its second command on) and, from its second command on, adapts its slip
   estimate with the period that ended.

Two differences from :func:`~formation_core.swarm_model.simulate_swarm`, both at the level of
rounding: the plant, whose slip is constant here, moves along one exact arc per control period
rather than along ``plant_substep_s`` pieces of it (``exact_substeps=True`` restores those), and a
batch's weighted sums over an observer's sources are accumulated source by source where one
robot's are BLAS products (fused multiply-adds).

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
from formation_core.kinematics import ConstantSlip, integrate_pose, plant_wheels
from formation_core.leader import LeaderMode
from formation_core.observer import (
    EstimateArrays,
    carry,
    initial_update,
    leader_state,
    observer_update,
    printed_update,
)
from formation_core.profiles import integrate_reference
from formation_core.steps import follower_step, leader_step
from formation_core.swarm_model import RobotConfig, SwarmConfig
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
    adaptive (B, N) bool: adaptive (True) or fixed (False) mode of every robot in every run (the
    leader's adaptive mode is the reversible law, whatever mode the config names).
    initial_pose (B, N, 3): x [m], y [m], theta [rad] of every robot in every run.
    Robots are in :attr:`names` order: the leader first, then the followers as in the config.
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

    base_slip = [_constant_slip(r) for r in robots] if slip is None else []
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


def _constant_slip(r: RobotConfig) -> tuple[float, float]:
    if not isinstance(r.slip, ConstantSlip):
        raise BatchError(f"{r.name}: slip {type(r.slip).__name__}: the batch core models constant "
                         "slip only (give each run's slip)")
    return r.slip.left, r.slip.right


def _adaptive_mode(r: RobotConfig) -> bool:
    if r.role is Role.LEADER:
        if r.leader_mode not in (LeaderMode.ADAPTIVE, LeaderMode.FIXED):
            raise BatchError(f"{r.name}: leader mode {r.leader_mode.value!r}: the batch core runs "
                             "adaptive and fixed only")
        return r.leader_mode is LeaderMode.ADAPTIVE
    return r.follower_mode is FollowerMode.ADAPTIVE


@dataclass(frozen=True)
class BatchLayout:
    """What the batch shares: one leader, F followers with one set of gains, who hears whom."""

    leader: RobotConfig
    followers: list[RobotConfig]
    sources: NDArray[np.intp]  # (F, S): node index (0 leader, 1 + f follower f) of each source
    weights: FloatArray  # (F, S): a_ij, a_i0; zero for padding
    offsets: FloatArray  # (F, 2)


def layout(config: SwarmConfig) -> BatchLayout:
    """The :class:`BatchLayout` of ``config``; :class:`BatchError` for what the batch cannot run."""
    robots = ordered_robots(config)
    leader, followers = robots[0], robots[1:]
    if config.reference_profile is None:
        raise BatchError("the batch core needs a reference profile for the leader")
    _same(robots, "geometry", "every robot")
    if followers:
        for name in ("follower_gains", "observer_gains", "zoh_compensation", "offset_frame",
                     "delay_aware", "adaptation_max_error_m", "identifier"):
            _same(followers, name, "every follower")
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
    return BatchLayout(leader, followers, sources, weights, offsets)




def _same(robots: Sequence[RobotConfig], name: str, who: str) -> None:
    values = {repr(getattr(r, name)) for r in robots}
    if len(values) > 1:
        raise BatchError(f"{name} differs between robots ({', '.join(r.name for r in robots)}): "
                         f"the batch core needs one for {who}")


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
        self.substep_s = config.plant_substep_s if exact_substeps else self.period_s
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
                "offset_world": np.zeros((B, n, N, 2)), "reference_pose": self.reference_pose}

    def _true_slip(self, t: float, x: Any, y: Any) -> FloatArray:
        return self.slip

    def step(self, k: int) -> None:
        """Tick k: plants, observers, controllers, metrics."""
        state, lay, h, rec = self.state, self.layout, self.period_s, self.recorded
        adaptive = self.runs.adaptive
        B, N = self.slip.shape[:2]
        t, t_prev = k * h, (k - 1) * h
        # 1. plants to t
        if k > 0:
            state.pose, v, w = integrate_pose(state.pose, state.twist[..., 0], state.twist[..., 1],
                                              state.wheels, self._true_slip, lay.leader.geometry,
                                              t_prev, t, self.substep_s)
            state.twist = stack_last(v, w)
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
        wheels[:, 0] = _command_leader(state, lay, self.reference_pose[k], self.reference_velocity,
                                       k, h, adaptive[:, 0])
        commanded = np.flatnonzero(state.started)
        if commanded.size:
            _command_followers(state, lay, wheels, commanded, h, adaptive[:, 1:])
        state.wheels = wheels
        if self.record:
            rec["offset_world"][:, k, 1:] = state.offset_world
            rec["slip_estimate"][:, k] = state.mu_hat  # the estimates tick k commanded with
        self.metrics.add(k, state.pose, self.reference_pose[k], state.offset_world, state.started)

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
    assert profile is not None
    h = 1.0 / config.rate_hz
    pose = np.empty((n, 3))
    velocity = np.zeros((n, 2))
    current = np.asarray(config.reference_pose, dtype=float)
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
    for k, r in enumerate([lay.leader, *lay.followers]):  # fixed mode believes mu = 1
        mu_hat[:, k] = np.where(runs.adaptive[:, k], r.initial_slip_estimate, 1.0)[:, None]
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
                    k: int, h: float, adaptive: BoolArray) -> FloatArray:
    """The leader's wheel command at tick k; adapts its slip estimate from its second command."""
    leader = lay.leader
    gains = leader.leader_gains
    assert gains is not None
    v_r, w_r = ref_vel[k]
    # as the node: v_r' is the backward difference of the last two reference samples
    v_r_dot = 0.0 if k == 0 else (v_r - ref_vel[k - 1, 0]) / h
    # fixed and adaptive share the law; fixed runs just do not adapt (and believe mu = 1)
    step = leader_step(
        state.mu_hat[:, 0], state.pose[:, 0], state.twist[:, 0, 0], state.twist[:, 0, 1], pose_ref,
        v_r, w_r, v_r_dot, gains=gains, mode=LeaderMode.ADAPTIVE, geometry=leader.geometry,
        horizon_s=0.5 * h if leader.zoh_compensation and k > 0 else 0.0,
        dt_s=h if k > 0 else 0.0, adapt=adaptive, identify=leader.identifier,
        evidence=_evidence_of(state.evidence, 0))
    state.mu_hat[:, 0] = step.next_slip_estimate
    _put_evidence(state.evidence, 0, step.evidence)
    return plant_wheels(step.v_command, step.omega_command, leader.geometry)


def _command_followers(state: BatchState, lay: BatchLayout, wheels: FloatArray, commanded: NDArray[np.intp],
                       h: float, adaptive: BoolArray) -> None:
    """Wheel commands of the followers that have an estimate; each adapts its slip estimate from
    its second command on."""
    first = lay.followers[0]
    gains, frame = first.follower_gains, first.offset_frame
    assert gains is not None
    everyone = commanded.size == len(lay.followers)
    cols: Any = slice(None) if everyone else commanded
    e = state.estimate if everyone else _take(state.estimate, cols)
    tx, ty, tth, tv, tw, ox, oy = target_of(
        e.pose[..., 0], e.pose[..., 1], e.pose[..., 2], e.v, e.omega, e.v_rate, e.omega_rate,
        lay.offsets[cols, 0], lay.offsets[cols, 1], frame)
    state.offset_world[:, cols] = stack_last(ox, oy)
    twist = state.twist[:, 1:][:, cols]
    stepped = state.stepped[commanded]  # from a follower's second command: ahead, and adapting
    step = follower_step(
        state.mu_hat[:, 1:][:, cols], state.pose[:, 1:][:, cols], twist[..., 0], twist[..., 1],
        stack_last(tx, ty, tth), tv, tw, gains=gains, mode=FollowerMode.ADAPTIVE,
        geometry=first.geometry, horizon_s=np.where(stepped & first.zoh_compensation, 0.5 * h, 0.0),
        dt_s=h, adapt=adaptive[:, cols] & stepped, max_error_m=first.adaptation_max_error_m,
        identify=first.identifier, evidence=_evidence_of(state.evidence, 1 + commanded))
    wheels[:, 1:][:, cols] = plant_wheels(step.v_command, step.omega_command, first.geometry)
    state.mu_hat[:, 1:][:, cols] = step.next_slip_estimate
    _put_evidence(state.evidence, 1 + commanded, step.evidence)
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
    first = lay.followers[0]
    gains = first.observer_gains
    assert gains is not None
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
    if running.size:
        everyone = running.size == F
        cols: Any = slice(None) if everyone else running
        own = est if everyone else _take(est, cols)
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
