"""The swarm model stepped for many runs at once: the tick of :mod:`formation_core.tick` over a
batch axis.

One scenario (a :class:`~formation_core.scenario.SwarmConfig`: who hears whom, the gains, the
reference) is run B times in lockstep (:class:`BatchRuns`), every run with its own true slip
per robot and wheel, its own initial poses and its own mode per robot (adapting or not); the
numpy model (:func:`formation_core.swarm_model.simulate_swarm`) is the same for one run. The
reference robot, the same in every run, is integrated once for all.

Per run it gives the metrics of SPEC 6 that ``swarm report`` computes from a bag: the leader's
tracking RMSE and the pooled formation RMSE of the followers (whole run and after 10 s), and the
RMSE of each follower; :func:`simulate_batch` accumulates them tick by tick, so a large batch needs
no memory for its trajectories unless it asks to record them.

:class:`BatchStepper` is that loop opened up, one tick per call, with what carries over from one
tick to the next in public types (:class:`~formation_core.tick.BatchLayout`,
:class:`~formation_core.tick.BatchState`, :class:`~formation_core.tick.BatchMetrics`): a floor
above this one may step some ticks itself on the same state.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.follower import FollowerMode
from formation_core.kinematics import unicycle_step
from formation_core.leader import adapts
from formation_core.profiles import integrate_reference
from formation_core.scenario import BatchError, RobotConfig, SwarmConfig
from formation_core.tick import (
    BatchLayout,
    BatchMetrics,
    BatchState,
    TickContext,
    TickInputs,
    initial_state,
    layout,
    ordered_robots,
    robot_major,
    tick,
)
from formation_core.topology import Role

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["LATE_START_S", "BatchError", "BatchLayout", "BatchMetrics", "BatchResult", "BatchRuns",
           "BatchState", "BatchStepper", "TickContext", "TickInputs", "layout", "monte_carlo",
           "nominal_slip", "runs_of", "simulate_batch", "tick"]


LATE_START_S = 10.0  # "after 10 s" metrics, as bringup_scripts.report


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

    What the ticks share and carry over is public: ``layout`` (:class:`BatchLayout`),
    ``context`` (:class:`TickContext`), ``state`` (:class:`BatchState`), ``metrics``
    (:class:`BatchMetrics`), ``slip`` (B, N, 2) robot-major, ``reference_pose`` (ticks, 3) and
    ``reference_velocity`` (ticks, 2) of R_r, the period ``period_s`` and the number of
    ``ticks`` (t = k * period_s, k < ticks); :meth:`inputs` gives a tick's
    :class:`TickInputs`. Whoever steps ticks on that state otherwise (from :meth:`steady` on,
    every tick is the same operations: :func:`tick` traced, say) leaves ``state`` and
    ``metrics`` as :meth:`step` would, and :meth:`result` reads them.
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
            robot = self.layout.robots[j]
            if not np.all(runs.slip[:, j] == nominal_slip(robot)):
                raise BatchError(f"{robot.name}: its slip varies (a ramp or patches), the same in "
                                 "every run: per-run slip is for constant slip only")
        self.reference_pose, self.reference_velocity = _reference(config, self.ticks)
        self.slip = robot_major((B, N, 2))
        self.slip[...] = runs.slip
        # varying slip is sampled as the sim samples it, at the start of each substep
        substep_s = config.plant_substep_s if exact_substeps or varying else self.period_s
        self.context = TickContext(self.layout, self.period_s, substep_s, self.slip, runs.adaptive,
                                   config.reference_profile is not None)
        self.state = initial_state(self.layout, runs.initial_pose, runs.adaptive)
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

    def inputs(self, k: int) -> TickInputs:
        """Tick k's inputs: t_k = k h and t_{k-1} as products (their difference is the period
        to the last bit of each tick), R_r at t_k, and, from the leader's second command on with
        ZOH compensation, R_r half a period ahead; v_r' as the node has it, the backward
        difference of the last two reference samples."""
        h, ref, vel = self.period_s, self.reference_pose[k], self.reference_velocity
        v_r, w_r = vel[k]
        ahead = None
        if self.layout.leader.zoh_compensation and k > 0:
            ahead = unicycle_step(ref, v_r, w_r, 0.5 * h)
        return TickInputs(k, (k - 1) * h, k * h, ref, ahead, v_r, w_r,
                          0.0 if k == 0 else (v_r - vel[k - 1, 0]) / h, k >= self.metrics.late_tick)

    def step(self, k: int) -> None:
        """Tick k: plants, observers, controllers, metrics (:func:`tick`)."""
        tick(self.context, self.state, self.metrics, self.inputs(k),
             self.recorded if self.record else None)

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
            names=[r.name for r in lay.robots],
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
