"""One step of each controller and of each observer, written once for every runner.

A *step* is everything a controller does with one odometry message, or an observer at one tick:
the runners (the nodes, one robot per message; the numpy model, one robot per call; the batch
and its compiled engine, arrays over runs) only gather the inputs and pass the outputs on. What
a step holds, so that no runner holds it:

controller (:func:`leader_step`, :func:`follower_step`)
  1. the tracking error at the odometry's time (what is published and judged), and the law's
     error, half a control period ahead when ``horizon_s`` > 0 (the command is held for a
     period, so its effect is centred there: zero-order-hold compensation);
  2. the law (:mod:`formation_core.leader`, :mod:`formation_core.follower`);
  3. the slip estimate's update, before the command (the rate and the evidence come from this
     tick's odometry, so updating first is just as causal, and no correction waits a period):
     where ``adapt`` allows it (the runner's facts: the robot has a control period behind it,
     its mode adapts, nothing overrode its command), over a period that is one
     (0 < ``dt_s`` <= :data:`MAX_STEP_S`): the gradient (tracking-error) update, for a follower
     only outside the dead zone (no gradient update while the position error exceeds
     ``max_error_m``), then the identification from motion (``identify``: the wheel travel
     commanded against the travel measured from pose increments,
     :mod:`formation_core.adaptation`); each projected on the slip bounds;
  4. the command, compensated by the updated estimate (SPEC 1);
  5. whether the command is finite (:meth:`ControllerStep.finite`): a runner stops a robot whose
     command is not.
observer (:func:`observe`)
  the choice between a first estimate (the mean of what is heard), a restart after isolation
  and a step of the law, and the refusal of a non-finite result.

Every argument may be one robot's (floats, a pose (3,), a slip estimate (2,)) or a batch's
(arrays with leading dimensions); ``adapt`` and ``horizon_s`` may then be arrays over them.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from formation_core import slipmap
from formation_core.adaptation import (
    IdentifierGains,
    PeriodTravel,
    SlipEvidence,
    anchored_at,
    first_evidence,
    gather_evidence,
    identified,
    noise_variance,
    period_travel,
    restarted,
    slip_uncertainty,
    update_slip_estimate,
    wheel_noise,
)
from formation_core.angles import FloatArray, Real, RealResult, components, is_batch, reals
from formation_core.follower import FollowerCommand, FollowerGains, FollowerMode, follower_law
from formation_core.kinematics import (
    CommandHistory,
    WheelGeometry,
    compensated_twist,
    plant_wheels,
    unicycle_step,
)
from formation_core.leader import (
    LeaderCommand,
    LeaderGains,
    LeaderMode,
    adapts,
    leader_law,
    tracking_error,
)
from formation_core.observer import (
    LeaderEstimate,
    ObserverGains,
    ObserverMode,
    Source,
    first_sources,
    initial_estimate,
    observer_step,
    ordered_step,
)
from formation_core.slipmap import MapGrid, MapState

MAX_STEP_S = 0.1  # a longer gap between two steps is not a control period: no adaptation over it


@dataclass(frozen=True)
class ControllerStep:
    """What one controller step gives (floats for one robot, arrays over a batch)."""

    v_command: RealResult  # [m/s] the slip-compensated twist to send
    omega_command: RealResult  # [rad/s]
    error: FloatArray  # (x_e, y_e, theta_e) to the target at the odometry's time
    slip_estimate: FloatArray  # (..., 2) the estimate before this step
    next_slip_estimate: FloatArray  # (..., 2) after this step's adaptation: the command's
    law: LeaderCommand | FollowerCommand | None  # None: open loop (no law ran)
    evidence: SlipEvidence | None = None  # what the slip identifier carries to the next step
    slip_map: MapState | None = None  # the robot's slip map after this step (None: no map)
    fed: Any = False  # (..., 2) where the map's slip was fed forward into the estimate

    def finite(self) -> bool:
        """Whether the command and the adaptation are finite (a runner stops the robot if not)."""
        rates = [] if self.law is None else np.ravel(self.law.slip_rate).tolist()
        values = [self.v_command, self.omega_command, *rates,
                  *np.ravel(self.next_slip_estimate).tolist()]
        return all(math.isfinite(float(x)) for x in values)


def valid_period(dt_s: float) -> bool:
    """Whether ``dt_s`` since the previous step is a control period (adaptation integrates it)."""
    return 0.0 < dt_s <= MAX_STEP_S


def errors(pose: ArrayLike, v: Real, omega: Real, target: ArrayLike, target_v: Real,
           target_omega: Real, horizon_s: Real, target_ahead: ArrayLike | None = None
           ) -> tuple[FloatArray, FloatArray]:
    """The tracking error at the odometry's time and the law's: both robot and target carried
    ``horizon_s`` ahead along their twists (where ``horizon_s`` > 0; an array selects per robot).
    ``target_ahead``: the target already carried (a runner that has it for every run at once)."""
    error = tracking_error(pose, target)
    if not is_batch(horizon_s) and not horizon_s > 0.0:
        return error, error
    if target_ahead is None:
        target_ahead = unicycle_step(target, target_v, target_omega, horizon_s)
    ahead = tracking_error(unicycle_step(pose, v, omega, horizon_s), target_ahead)
    if not is_batch(horizon_s):
        return error, ahead
    later = np.asanyarray(horizon_s) > 0.0
    if later.all():
        return error, ahead
    return error, np.where(later[..., None], ahead, error)


def _where(mask: Any, if_true: Any, if_false: Any) -> Any:
    """``if_true`` where ``mask`` holds (per robot, over a trailing wheel axis), else ``if_false``."""
    if not is_batch(mask):
        return if_true if mask else if_false
    return np.where(np.asanyarray(mask)[..., None], if_true, if_false)


def learn(slip_estimate: ArrayLike, slip_rate: ArrayLike, dt_s: float,
          bounds: tuple[float, float], adapt: Any, track: Any = True,
          identify: IdentifierGains | None = None, evidence: SlipEvidence | None = None,
          pose: ArrayLike | None = None, geometry: WheelGeometry | None = None,
          measured_dt_s: float | None = None, travel: PeriodTravel | None = None
          ) -> tuple[FloatArray, SlipEvidence | None]:
    """The slip estimate after a step, and the identifier's evidence (its filter; the held wheels
    are the runner's to set, :func:`_held`). ``measured_dt_s``: the interval the pose increment
    covers, where it is not ``dt_s`` (a late pose source: the interval between measurements).

    Where ``adapt`` holds over a control period ``dt_s``: the gradient (tracking-error) update,
    where ``track`` also holds (outside the dead zone), then the identifier's step on the travel
    of the period that ended, each projected on ``bounds``. Elsewhere the estimate keeps its
    value and the period does not enter the evidence (an overridden command is not the robot's):
    the filter anchors its travel at ``pose`` anew. ``travel``: the period's
    (:func:`period_travel_of`), where the step has it already.
    """
    mu = reals(slip_estimate)
    span = dt_s if measured_dt_s is None else measured_dt_s
    if not (valid_period(dt_s) and valid_period(span)) or (not is_batch(adapt) and not adapt):
        if identify is None or evidence is None:
            return mu, evidence
        assert geometry is not None and pose is not None
        return mu, anchored_at(evidence, pose, identify, geometry.half_track_m)
    tracked = _where(track, update_slip_estimate(mu, slip_rate, dt_s, bounds), mu)
    if identify is None or evidence is None:
        return _where(adapt, tracked, mu), evidence
    assert geometry is not None and pose is not None
    evidence = gather_evidence(evidence, pose, span, geometry.radius_m, geometry.half_track_m,
                               identify, bounds, adapt, travel)
    learned = identified(tracked, evidence, identify, bounds)
    return _where(adapt, learned, mu), evidence


@dataclass(frozen=True)
class MapInputs:
    """What a step needs for the slip map (issue 28): the robot's map state, its grid, the time
    of the odometry [s], how far ahead the feed-forward looks (half the control period) and the
    robot's slip bounds."""

    state: MapState
    grid: MapGrid
    t_s: float
    lead_s: Any
    bounds: tuple[float, float] | None = None  # the robot's slip bounds (what is written, fed)


def period_travel_of(evidence: SlipEvidence | None, seen: ArrayLike, dt_s: float,
                     measured_dt_s: float | None, adapt: Any, geometry: WheelGeometry
                     ) -> PeriodTravel | None:
    """What the period that ended tells the identifier and the slip map
    (:func:`formation_core.adaptation.period_travel`), or None where it is not a control period
    (nothing is learnt from it)."""
    span = dt_s if measured_dt_s is None else measured_dt_s
    if evidence is None or not (valid_period(dt_s) and valid_period(span)) or (
            not is_batch(adapt) and not adapt):
        return None
    return period_travel(evidence, seen, span, geometry.radius_m, geometry.half_track_m, adapt)


def mapped(slip_map: MapInputs | None, before_mu: Any, new: Any, after: SlipEvidence | None,
           identify: IdentifierGains | None, travel: PeriodTravel | None,
           pose: ArrayLike, seen: ArrayLike, v: Real, geometry: WheelGeometry
           ) -> tuple[Any, SlipEvidence | None, MapState | None, Any]:
    """The slip map's part of a step, after :func:`learn`: the period that ended is recorded in
    the cell it was spent in (``travel``: :func:`period_travel_of`; None: it does not count),
    then, where the robot crosses into another cell, the map's slip there is fed forward into the
    estimate and the filter (:mod:`formation_core.slipmap`). Returns the estimate, the evidence,
    the map state and where it fed forward. Without a map or an identifier (the map is built
    from its evidence): as is."""
    if slip_map is None or identify is None:
        return new, after, None if slip_map is None else slip_map.state, False
    grid, t_s, bounds = slip_map.grid, slip_map.t_s, slip_map.bounds
    if travel is None or after is None:  # a first step (no evidence yet), or no control period
        zeros = np.zeros(np.shape(slip_map.state.visit.commanded))
        counted, commanded, measured = False, zeros, zeros
    else:
        counted, commanded, measured = travel.held, travel.commanded, travel.measured
    noise = zeros if after is None else wheel_noise(after, identify, geometry.half_track_m)
    state = slipmap.record(slip_map.state, seen, counted, commanded, measured, noise, t_s, grid,
                           bounds)
    if after is None:
        return new, after, state, False
    where = slipmap.crossing(pose, v, slip_map.lead_s, grid, slip_map.state.visit.cell)
    if not np.any(where.crossing):  # most steps: nothing to blend
        return new, after, state, False
    state = slipmap.settle(state, t_s, grid, where.crossing, bounds)  # the cell it leaves, read
    variance = slip_uncertainty(after) ** 2
    fed = slipmap.feed_forward(state, new, variance, where, t_s, grid, before_mu)
    mu = fed.slip_estimate if bounds is None else np.clip(fed.slip_estimate, *bounds)
    return mu, restarted(after, mu, fed.variance, fed.fed), state, fed.fed


def _held(evidence: SlipEvidence | None, identify: IdentifierGains | None, pose: ArrayLike,
          v_command: Any, omega_command: Any, geometry: WheelGeometry, slip_estimate: Any
          ) -> SlipEvidence | None:
    """The evidence carried to the next step: this step's pose and the wheels now commanded."""
    if identify is None:
        return None
    wheels = plant_wheels(v_command, omega_command, geometry)
    if evidence is None:
        return first_evidence(pose, wheels, slip_estimate, identify, geometry.half_track_m)
    return evidence._replace(pose=reals(pose), wheels=wheels)


def may_adapt_at(error: ArrayLike, max_error_m: float) -> Any:
    """Whether the step may adapt at tracking ``error``: not while the position error exceeds
    ``max_error_m`` (0: it always may).

    A robust modification beyond the paper, of the dead-zone kind: far from its target a robot is
    dominated by the transient (a rejoin after a dropout, a big formation switch), saturates, and
    the gradient law would read the gap as slip and wind the estimate up against its bounds. V2's
    guarantee holds wherever the law adapts; frozen, the estimate keeps its last value.
    """
    if max_error_m <= 0.0:
        return True
    x, y, _ = components(error)
    return x * x + y * y <= max_error_m * max_error_m


NOISE_DEAD_ZONE = 4.0  # the gradient laws adapt only on a position error above this many noise widths


def beyond_noise(error: ArrayLike, evidence: SlipEvidence | None,
                 identify: IdentifierGains | None) -> Any:
    """Whether the tracking ``error`` says more than the pose noise: the gradient laws adapt only
    on a position error over :data:`NOISE_DEAD_ZONE` times the pose source's noise (estimated by
    the identifier, or declared). A dead zone of the robust-adaptive kind: inside it the error is
    the noise's, and the gradient law, which multiplies it by commands it also drives, would turn
    its second moment into a drift of the estimate (at rest, 10 mm of noise took a follower's
    estimate from 1.5 to 0.5 / 3.3 in 20 s). Without an identifier: always."""
    if identify is None or evidence is None:
        return True
    x, y, _ = components(error)
    width = NOISE_DEAD_ZONE * NOISE_DEAD_ZONE * noise_variance(evidence, identify)[..., 0]
    beyond = x * x + y * y > width
    return beyond if is_batch(beyond) else bool(beyond)


def _both(a: Any, b: Any) -> Any:
    """``a and b`` for flags that may be per robot of a batch."""
    if not is_batch(a) and not is_batch(b):
        return bool(a) and bool(b)
    return np.logical_and(a, b)


def leader_step(
    slip_estimate: ArrayLike, pose: ArrayLike, v: Real, omega: Real,
    reference_pose: ArrayLike, v_r: Real, omega_r: Real, v_r_dot: Real, *,
    gains: LeaderGains, mode: LeaderMode, geometry: WheelGeometry,
    horizon_s: Real, dt_s: float, adapt: Any, reference_ahead: ArrayLike | None = None,
    identify: IdentifierGains | None = None, evidence: SlipEvidence | None = None,
    measured_pose: ArrayLike | None = None, measured_dt_s: float | None = None,
    slip_map: MapInputs | None = None,
) -> ControllerStep:
    """The leader's step at its odometry (pose, v, omega) against the reference R_r at the same
    time (pose, v_r, omega_r and v_r' of the reversible law); see the module docstring.
    ``reference_ahead``: R_r already carried ``horizon_s`` ahead (:func:`errors`).
    ``measured_pose``: with a late pose source, the pose as measured (``pose`` is then carried
    to now): the identifier learns from measured motion, never from its own prediction, over
    ``measured_dt_s``, the interval between that pose's measurement and the one before.

    ``open_loop`` drives the reference's velocities compensated by the estimate, which never
    adapts; ``fixed`` runs the law and never adapts (its estimate is 1, set by the runner).
    """
    mu = reals(slip_estimate)
    error, law_error = errors(pose, v, omega, reference_pose, v_r, omega_r, horizon_s,
                              reference_ahead)
    if mode is LeaderMode.OPEN_LOOP:
        v_cmd, w_cmd = compensated_twist(v_r, omega_r, mu, geometry)
        return ControllerStep(v_cmd, w_cmd, error, mu, mu, None,
                              slip_map=None if slip_map is None else slip_map.state)
    law = leader_law(law_error, v_r, omega_r, v_r_dot, gains, mode, geometry.half_track_m)
    if not adapts(mode):
        adapt = False
    seen = pose if measured_pose is None else measured_pose
    travel = None if slip_map is None else period_travel_of(evidence, seen, dt_s, measured_dt_s,
                                                            adapt, geometry)
    new, evidence = learn(mu, law.slip_rate, dt_s, gains.slip_bounds, adapt,
                          beyond_noise(error, evidence, identify), identify, evidence, seen,
                          geometry, measured_dt_s, travel)
    new, evidence, state, fed = mapped(slip_map, mu, new, evidence, identify, travel, pose, seen,
                                       v, geometry)
    v_cmd, w_cmd = compensated_twist(law.v_desired, law.omega_desired, new, geometry)
    return ControllerStep(v_cmd, w_cmd, error, mu, new, law,
                          _held(evidence, identify, seen, v_cmd, w_cmd, geometry, new), state, fed)


def follower_step(
    slip_estimate: ArrayLike, pose: ArrayLike, v: Real, omega: Real,
    target: ArrayLike, target_v: Real, target_omega: Real, *,
    gains: FollowerGains, mode: FollowerMode, geometry: WheelGeometry,
    horizon_s: Real, dt_s: float, adapt: Any, max_error_m: float = 0.0,
    identify: IdentifierGains | None = None, evidence: SlipEvidence | None = None,
    measured_pose: ArrayLike | None = None, measured_dt_s: float | None = None,
    slip_map: MapInputs | None = None,
) -> ControllerStep:
    """A follower's step at its odometry (pose, v, omega) against its formation target (pose,
    v, omega: :func:`formation_core.follower.target_of`); see the module docstring and
    :func:`leader_step` for ``measured_pose`` and ``measured_dt_s``."""
    mu = reals(slip_estimate)
    error, law_error = errors(pose, v, omega, target, target_v, target_omega, horizon_s)
    law = follower_law(law_error, target_v, target_omega, gains, mode, geometry.half_track_m)
    if mode is FollowerMode.FIXED:
        adapt = False
    seen = pose if measured_pose is None else measured_pose
    travel = None if slip_map is None else period_travel_of(evidence, seen, dt_s, measured_dt_s,
                                                            adapt, geometry)
    new, evidence = learn(mu, law.slip_rate, dt_s, gains.slip_bounds, adapt,
                          _both(may_adapt_at(error, max_error_m),
                                beyond_noise(error, evidence, identify)),
                          identify, evidence, seen, geometry, measured_dt_s, travel)
    new, evidence, state, fed = mapped(slip_map, mu, new, evidence, identify, travel, pose, seen,
                                       v, geometry)
    v_cmd, w_cmd = compensated_twist(law.v_desired, law.omega_desired, new, geometry)
    return ControllerStep(v_cmd, w_cmd, error, mu, new, law,
                          _held(evidence, identify, seen, v_cmd, w_cmd, geometry, new), state, fed)


def observe(
    estimate: LeaderEstimate | None,
    heard: Sequence[Source] | Sequence[tuple[float, LeaderEstimate]],
    gains: ObserverGains,
    t_s: float,
    mode: ObserverMode = ObserverMode.ORDERED,
    restart_after_s: float = math.inf,
    tolerate: int = 0,
) -> LeaderEstimate | None:
    """An observer's estimate at tick ``t_s`` from its previous one and what it heard (weight,
    estimate, and for the ordered mode the source's previous sample and whether it is upstream:
    :class:`formation_core.observer.Source`; pairs are sources that are not upstream).

    In the paper's and the delay-aware modes every estimate heard is stamped at or before the
    previous tick; in the ordered mode an upstream source's may be of ``t_s`` itself.
    A first estimate, or one older than ``restart_after_s`` (back from isolation), starts from
    the weighted mean of what is heard (the ordered mode: of the sources it sums,
    :func:`formation_core.observer.ordered_weights`); otherwise the law steps (with nothing
    heard, the estimate coasts along its rates). None: nothing to start from, or a non-finite
    step result (the observer then starts again from its sources). ``tolerate`` = F: the
    resilient step (W-MSR, :func:`formation_core.observer.msr_trimmed`; not the paper's mode).
    """
    sources = [s if isinstance(s, Source) else Source(s[0], s[1]) for s in heard]
    if estimate is None or t_s - estimate.stamp_s > restart_after_s:
        if mode is ObserverMode.ORDERED:
            first = first_sources(sources)
        else:
            first = [(s.weight, s.estimate) for s in sources]
        return initial_estimate(first, t_s) if first else None
    if mode is ObserverMode.ORDERED:
        new = ordered_step(estimate, sources, gains, t_s, tolerate)
    else:
        new = observer_step(estimate, [(s.weight, s.estimate) for s in sources], gains, t_s,
                            mode is ObserverMode.DELAY_AWARE, tolerate)
    values = (*new.pose, *new.pose_rate, new.v, new.v_rate, new.omega, new.omega_rate)
    return new if all(math.isfinite(float(x)) for x in values) else None


class LatePoses:
    """A controller's view of a late pose source (issue 18: latency, survived).

    A pose stamped ``stamp`` was measured at ``stamp - latency_s`` (``latency_s``: the known
    latency of a source that stamps on arrival; 0 for one that stamps with the measurement time,
    whose stamp says it all). :meth:`to_now` carries it forward to now with the wheel speeds this
    controller commanded since (:meth:`sent`) and its slip estimate, so that the step sees the
    robot where it is, and answers at now. The identifier must learn from measured motion, so
    the step is given the measured pose (:attr:`measured_pose`) and, through :meth:`evidence`,
    the wheel speeds held over the measured interval.
    """

    def __init__(self, latency_s: float, stamped_at_measurement: bool, geometry: WheelGeometry,
                 keep_s: float = 2.0) -> None:
        self.latency_s = float(latency_s)
        self.late = stamped_at_measurement or self.latency_s > 0.0  # else poses are taken as now
        self.geometry = geometry
        self.commands = CommandHistory(keep_s)
        self.measured_pose: FloatArray | None = None  # None: the last pose was not late
        self._measured_s: float | None = None
        self._previous_s: float | None = None

    def to_now(self, stamp_s: float, now_s: float, pose: ArrayLike, v: float, omega: float,
               slip_estimate: ArrayLike) -> tuple[float, FloatArray, float, float]:
        """(time, pose, v, omega) of the robot now, from a pose stamped ``stamp_s``."""
        measured_s = stamp_s - self.latency_s
        self._previous_s, self._measured_s = self._measured_s, measured_s
        if not self.late or now_s - measured_s <= 1e-9:
            self.measured_pose = None
            return stamp_s, reals(pose), v, omega
        self.measured_pose = reals(pose)
        predicted, v_now, w_now = self.commands.predict(pose, measured_s, now_s, slip_estimate,
                                                        self.geometry)
        return now_s, predicted, v_now, w_now

    def answer_ns(self, stamp_ns: int, now_ns: int) -> int:
        """The stamp of an answer to a pose stamped ``stamp_ns``: now, for a late source."""
        return max(stamp_ns, now_ns) if self.late else stamp_ns

    def sent(self, t_s: float, v_command: float, omega_command: float) -> None:
        """The command sent at ``t_s`` (a stop included): held from then on."""
        self.commands.add(t_s, plant_wheels(v_command, omega_command, self.geometry))

    @property
    def measured_interval_s(self) -> float | None:
        """The interval between the last two measurements (what the last pose increment covers),
        for a late pose; None otherwise (the step's own period is the interval)."""
        if self.measured_pose is None or self._previous_s is None or self._measured_s is None:
            return None
        return self._measured_s - self._previous_s

    def evidence(self, evidence: SlipEvidence | None) -> SlipEvidence | None:
        """The identifier's evidence for a late pose: the wheels held over the measured interval."""
        if evidence is None or self.measured_pose is None or self._previous_s is None:
            return evidence
        assert self._measured_s is not None
        return evidence._replace(wheels=self.commands.held(self._previous_s, self._measured_s))
