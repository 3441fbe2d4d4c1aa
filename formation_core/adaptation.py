"""Per-wheel slip adaptation shared by the leader and follower laws (SPEC 2 eq. 37, SPEC 4)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import components, cos, is_batch, reals, sin, sinc, stack_last, wrap_angle


def check_adaptation(adaptation_gain: tuple[float, float], slip_bounds: tuple[float, float]) -> None:
    """Raise ValueError unless every beta_k > 0 and 0 < low < high."""
    if min(adaptation_gain) <= 0.0:
        raise ValueError(f"adaptation_gain must be > 0, got {adaptation_gain!r}")
    low, high = slip_bounds
    if not 0.0 < low < high:
        raise ValueError(f"slip_bounds must satisfy 0 < low < high, got {slip_bounds!r}")


def update_slip_estimate(
    slip_estimate: ArrayLike, slip_rate: ArrayLike, dt: float, bounds: tuple[float, float]
) -> NDArray[np.float64]:
    """One step of the slip update with projection onto ``bounds``.

    Clipping the Euler step is the discrete projection operator: it never moves the estimate away
    from a true slip that lies inside the bounds, so V2 keeps its non-increasing property.
    """
    stepped = reals(slip_estimate) + dt * reals(slip_rate)
    return np.clip(stepped, bounds[0], bounds[1])


# -- slip identification from motion (beyond the paper) ---------------------------------------
#
# The gradient law above learns mu_hat only from the tracking error, so it stalls when tracking
# is good. What the robot did tells the slip directly: wheel k commanded at u_k [rad/s] rolls the
# ground at r u_k / mu_k. Over a control period the travel commanded at mu = 1, c_k = r u_k dt,
# is known exactly (the controller chose it); the ground travel of that wheel, g_k = S -/+ R
# dtheta (S the distance along the path), is measured from pose increments and carries the pose
# source's noise. So the noise is in g, not in c, and the estimator regresses the measured travel
# on the commanded one: it identifies the inverse slip rho_k = 1/mu_k in
#
#     y_k(t) = m_k(t) + e_k(t),      m_k(t) = m_k(t - dt) + rho_k c_k(t)
#
# where y_k is the running sum of the measured increments (its noise telescopes: e_k(t) is the
# pose noise of the last pose alone, white, not a sum) and m_k the true travel. A two-state
# Kalman filter per wheel, (m_k, rho_k) with rho_k a slow random walk (slip changes: patches,
# ramps), gives the conditional mean of rho_k and its variance. Since c_k depends only on poses
# before the period, the filter stays the exact conditional mean in closed loop, so noise does not
# bias it (the old normalised-gradient step on c - mu_hat g had the noisy g as its regressor and
# normaliser: E[step] held -gamma mu_hat E[n^2]/(g^2 + g0^2), a pull to zero at rest).
#
# The noise e_k need not be declared: the residual of each period, d = g - rho c, is
# e(t) - e(t - dt) plus a slip mismatch that changes slowly, so its lag-1 autocovariance is
# -sigma^2: the estimator keeps -d(t) d(t - dt) in forgetting sums, on the path (position noise
# [m]) and on the turn (heading noise [rad]) separately. A topology may fix either instead.
#
# The slip estimate mu_hat then takes a share of the way to the filter's 1/rho_k:
#
#     mu_hat_k += gamma w_k (1/rho_k - mu_hat_k),   w_k = clip(2 - s_k/s0, 0, 1)
#
# with s_k the filter's relative standard deviation: nothing is learnt while the evidence is
# weaker than 2 s0 (a robot at rest, or one whose pose noise hides its motion), all of gamma once
# it is better than s0. For 0 < gamma <= 1 the step maps mu_hat_k - mu_k to a share (1 - gamma w)
# of itself plus gamma w times the filter's error, which is zero-mean: V2's slip term does not
# increase in expectation outside the filter's noise ball (docs/laws.md).
# Pose increments are used, never the odometry's twist: a real robot's twist often comes from its
# encoders, which cannot see slip. The distance along the path of one control period is the
# displacement projected on the mid heading, over sinc(dtheta/2) (exact for an arc); the turn of a
# period is unwrapped around the turn the wheels were commanded to make, not into (-pi, pi].

POSE_NOISE_FLOOR_M = 1e-5  # below this a pose source is taken as clean (the filter's R floor)
HEADING_NOISE_FLOOR_RAD = 2e-5
PRIOR_POSE_NOISE_M = 1e-3  # what the noise estimate starts from, worth PRIOR_NOISE_SAMPLES periods
PRIOR_HEADING_NOISE_RAD = 2e-3
PRIOR_NOISE_SAMPLES = 10.0
PRIOR_RELATIVE_STD = 0.5  # the filter's prior on 1/mu: the estimate's, at 50 % (slip unknown)
TRAVEL_MODEL_ERROR = 1e-3  # share of a period's commanded travel the plant model may miss
# a change of slip (a patch): the filter's normalised innovations, averaged over SURPRISE_TIME_S,
# leave +-SURPRISE_LEVEL (white unit noise averages to +-0.23 there), and its 1/mu becomes
# uncertain again (RELEARN_RELATIVE_STD), so that it learns the new slip at once
SURPRISE_TIME_S = 0.2
SURPRISE_LEVEL = 1.0
RELEARN_RELATIVE_STD = 0.1


@dataclass(frozen=True)
class IdentifierGains:
    """gain (gamma) in (0, 1]: the share of the way to the identified slip taken per step;
    slip_drift_per_s [1/sqrt(s)] > 0: how fast the inverse slip may wander, relative to itself
    (the filter's random walk; a patch, a jump, is caught by the filter's surprise);
    confidence (s0) > 0: the filter's relative standard deviation below which its result is
    taken in full (nothing above 2 s0); pose_noise_m [m],
    heading_noise_rad [rad] >= 0: the pose source's noise, if known (0: estimated online);
    noise_time_s [s] > 0: forgetting time of the online noise estimate."""

    gain: float
    slip_drift_per_s: float = 0.002
    confidence: float = 0.01
    pose_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    noise_time_s: float = 10.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"identification gain must be in (0, 1], got {self.gain!r}")
        for name in ("slip_drift_per_s", "confidence", "noise_time_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"identification {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("pose_noise_m", "heading_noise_rad"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


class SlipEvidence(NamedTuple):
    """What the identifier carries from one step to the next (arrays (..., k) over a batch; the
    wheel axis k is (left, right), the noise axis (path, turn))."""

    pose: Any  # (..., 3) the pose at the last step
    wheels: Any  # (..., 2) [rad/s] the wheel speeds commanded at the last step (held since);
    #              NaN: the period since is not the step's (a stop, an override): not learnt from
    travel: Any  # (..., 2) [m] the filter's true travel since, minus the measured (m - y)
    inverse: Any  # (..., 2) the filter's 1/mu
    var_travel: Any  # (..., 2) [m^2] its covariance: var(m)
    cov: Any  # (..., 2) [m] cov(m, 1/mu)
    var_inverse: Any  # (..., 2) var(1/mu)
    residual: Any  # (..., 2) the last period's residual, on the path [m] and the turn [rad]
    noise: Any  # (..., 2) forgetting sums of -d(t) d(t - dt) (path [m^2], turn [rad^2])
    noise_weight: Any  # (..., 2) their weights [periods]
    surprise: Any  # (..., 2) the filter's normalised innovations, averaged (a change of slip)


def first_evidence(pose: ArrayLike, wheels: ArrayLike, slip_estimate: ArrayLike,
                   gains: IdentifierGains, half_track_m: float) -> SlipEvidence:
    """The evidence after a robot's first step: nothing travelled yet, the filter's 1/mu the
    estimate's, uncertain (:data:`PRIOR_RELATIVE_STD`), the noise at its prior."""
    p, u = reals(pose), reals(wheels)
    zeros = u * 0.0
    inverse = 1.0 / reals(slip_estimate) + zeros
    prior = stack_last(zeros[..., 0] + PRIOR_POSE_NOISE_M**2,
                       zeros[..., 1] + PRIOR_HEADING_NOISE_RAD**2)
    weight = zeros + PRIOR_NOISE_SAMPLES
    evidence = SlipEvidence(p, u, zeros, inverse, zeros, zeros,
                            (PRIOR_RELATIVE_STD * inverse) ** 2, zeros, prior * weight, weight,
                            zeros)
    return evidence._replace(var_travel=zeros + wheel_noise(evidence, gains, half_track_m))


def interrupted(evidence: SlipEvidence | None) -> SlipEvidence | None:
    """The evidence after a period that was not the step's (a stop, a held robot): the next
    period is not learnt from; what the filter knows of the slip and the noise is kept."""
    if evidence is None:
        return None
    return evidence._replace(wheels=evidence.wheels * np.nan)


def noise_variance(evidence: SlipEvidence, gains: IdentifierGains) -> Any:
    """(path [m^2], heading [rad^2]) variance of the pose source's noise: declared, or estimated."""
    estimate = evidence.noise / evidence.noise_weight
    path = np.maximum(estimate[..., 0], POSE_NOISE_FLOOR_M**2)
    turn = np.maximum(estimate[..., 1], HEADING_NOISE_FLOOR_RAD**2)
    if gains.pose_noise_m > 0.0:
        path = path * 0.0 + gains.pose_noise_m**2
    if gains.heading_noise_rad > 0.0:
        turn = turn * 0.0 + gains.heading_noise_rad**2
    return stack_last(path, turn)


def wheel_noise(evidence: SlipEvidence, gains: IdentifierGains, half_track_m: float) -> Any:
    """(..., 2) [m^2] variance of a wheel's measured travel at one pose: sigma_p^2 + R^2 sigma_th^2."""
    var = noise_variance(evidence, gains)
    each = var[..., 0] + half_track_m * half_track_m * var[..., 1]
    return stack_last(each, each)


def wheel_travel(previous: ArrayLike, pose: ArrayLike, half_track_m: float,
                 expected_turn: Any = 0.0) -> Any:
    """Ground travel (left, right) [m] of the wheels between two poses one period apart, along
    the arc through both; the turn is taken nearest ``expected_turn`` [rad] (what the wheels were
    commanded to turn), so a turn over pi in one period is not read backwards."""
    x0, y0, th0 = components(previous)
    x1, y1, th1 = components(pose)
    turn = expected_turn + wrap_angle(th1 - th0 - expected_turn)
    mid = th0 + 0.5 * turn
    along = ((x1 - x0) * cos(mid) + (y1 - y0) * sin(mid)) / sinc(turn / (2.0 * np.pi))
    return stack_last(along - half_track_m * turn, along + half_track_m * turn)


class PeriodTravel(NamedTuple):
    """What a control period tells (:func:`period_travel`; arrays (...,) and (..., 2))."""

    held: Any  # whether it counts: ``counted``, and the wheels held known
    commanded: Any  # [m] the wheels' travel commanded at mu = 1 (zero where it does not count)
    ground: Any  # [m] the ground travel the filter's 1/mu expects of that
    measured: Any  # [m] the ground travel measured from the pose increment


def period_travel(evidence: SlipEvidence, pose: ArrayLike, dt_s: float, wheel_radius_m: float,
                  half_track_m: float, counted: Any = True) -> PeriodTravel:
    """What the period of ``dt_s`` [s] that ended at ``pose`` tells (:class:`PeriodTravel`; the
    measured turn is taken nearest the one the filter expects): the identifier's inputs, and the
    slip map's."""
    e = evidence
    held = ~np.isnan(e.wheels[..., 0])
    if counted is not True:
        held = held & np.asanyarray(counted)
    wheels = np.where(held[..., None], e.wheels, 0.0)
    commanded = (wheel_radius_m * dt_s) * wheels
    ground = commanded * e.inverse
    measured = wheel_travel(e.pose, pose, half_track_m,
                            (ground[..., 1] - ground[..., 0]) / (2.0 * half_track_m))
    return PeriodTravel(held, commanded, ground, measured)


def gather_evidence(evidence: SlipEvidence, pose: ArrayLike, dt_s: float, wheel_radius_m: float,
                    half_track_m: float, gains: IdentifierGains, bounds: tuple[float, float],
                    counted: Any = True, travel: PeriodTravel | None = None) -> SlipEvidence:
    """The evidence after one more period of ``dt_s`` [s] (the measured interval) ending at
    ``pose``: the filter's predict and update on the wheels' commanded and measured travel, and
    the noise estimate's. Where ``counted`` (per robot of a batch) does not hold, or the wheels
    held are unknown (:func:`interrupted`), the period teaches nothing: the filter anchors its
    travel at ``pose`` and keeps what it knows of the slip. ``travel``: :func:`period_travel` of
    this period with these arguments, where the caller has it already (the slip map's step)."""
    e = evidence
    big_r = half_track_m
    held, commanded, ground, measured = (
        period_travel(e, pose, dt_s, wheel_radius_m, big_r, counted) if travel is None else travel)
    # the noise: the lag-1 autocovariance of the residuals is -sigma^2 (module comment)
    d = measured - ground
    residual = stack_last(0.5 * (d[..., 0] + d[..., 1]), (d[..., 1] - d[..., 0]) / (2.0 * big_r))
    keep = float(np.exp(-dt_s / gains.noise_time_s))
    noise = keep * e.noise - residual * e.residual
    weight = keep * e.noise_weight + 1.0
    r_meas = wheel_noise(e._replace(noise=noise, noise_weight=weight), gains, big_r)
    # the filter: predict (travel += rho c) and update on the measured travel
    drift = gains.slip_drift_per_s * e.inverse
    var_i = e.var_inverse + drift * drift * dt_s
    q_travel = (TRAVEL_MODEL_ERROR * commanded) ** 2
    var_t = e.var_travel + 2.0 * commanded * e.cov + commanded * commanded * var_i + q_travel
    cov = e.cov + commanded * var_i
    innovation = measured - (e.travel + ground)
    s = var_t + r_meas
    # a change of slip: the innovations' average leaves what white noise gives (constants above)
    share = 1.0 - float(np.exp(-dt_s / SURPRISE_TIME_S))
    surprise = (1.0 - share) * e.surprise + share * innovation / np.sqrt(s)
    relearn = np.maximum((RELEARN_RELATIVE_STD * e.inverse) ** 2, var_i)
    surprised = np.abs(surprise) > SURPRISE_LEVEL
    var_t = np.where(surprised, var_t + commanded * commanded * (relearn - var_i), var_t)
    cov = np.where(surprised, cov + commanded * (relearn - var_i), cov)
    var_i = np.where(surprised, relearn, var_i)
    s = var_t + r_meas
    k_t, k_i = var_t / s, cov / s
    low, high = 1.0 / bounds[1], 1.0 / bounds[0]
    learnt = SlipEvidence(
        reals(pose), e.wheels, e.travel + ground + k_t * innovation - measured,
        np.clip(e.inverse + k_i * innovation, low, high), var_t * (1.0 - k_t), cov * (1.0 - k_t),
        var_i - k_i * cov, residual, noise, weight, np.where(surprised, 0.0, surprise))
    anchored = anchored_at(e, pose, gains, big_r)
    if not is_batch(held) and not bool(held):
        return anchored
    if not is_batch(held):
        return learnt
    return SlipEvidence(*(np.where(held[..., None] if np.ndim(a) > np.ndim(held) else held, a, b)
                          for a, b in zip(learnt, anchored, strict=True)))


def anchored_at(evidence: SlipEvidence, pose: ArrayLike, gains: IdentifierGains,
                half_track_m: float) -> SlipEvidence:
    """The evidence after a period it did not learn from: the filter's travel anchored anew at
    ``pose`` (known to the pose noise), what it knows of the slip and the noise kept."""
    e = evidence
    return e._replace(pose=reals(pose), travel=e.travel * 0.0,
                      var_travel=wheel_noise(e, gains, half_track_m) + e.travel * 0.0,
                      cov=e.cov * 0.0, residual=e.residual * 0.0)


def restarted(evidence: SlipEvidence, slip: Any, variance: Any, where: Any) -> SlipEvidence:
    """The evidence with its filter's 1/mu restarted, where ``where`` (..., 2) holds, from the
    slip ``slip`` of variance ``variance`` (a prior from elsewhere: the slip map's, issue 28):
    uncorrelated with the travel, no surprise pending. Identification goes on from there."""
    e = evidence
    inverse = 1.0 / reals(slip)
    var_inverse = variance * inverse**4
    return e._replace(inverse=np.where(where, inverse, e.inverse),
                      var_inverse=np.where(where, var_inverse, e.var_inverse),
                      cov=np.where(where, 0.0, e.cov), surprise=np.where(where, 0.0, e.surprise))


def slip_uncertainty(evidence: SlipEvidence) -> Any:
    """(..., 2) the filter's standard deviation of the slip itself, sqrt(var(1/mu)) mu^2."""
    return np.sqrt(evidence.var_inverse) / (evidence.inverse * evidence.inverse)


def confidence(evidence: SlipEvidence, gains: IdentifierGains) -> Any:
    """(..., 2) the share w in [0, 1] of gamma the identifier takes: 1 while the filter's relative
    standard deviation is under s0, 0 from 2 s0 on."""
    relative = np.sqrt(evidence.var_inverse) / evidence.inverse
    return np.clip(2.0 - relative / gains.confidence, 0.0, 1.0)


def identified(slip_estimate: ArrayLike, evidence: SlipEvidence, gains: IdentifierGains,
               bounds: tuple[float, float]) -> Any:
    """The estimate after the identifier's step towards the filter's 1/rho (module comment),
    projected on ``bounds``."""
    mu = reals(slip_estimate)
    w = gains.gain * confidence(evidence, gains)
    return np.clip(mu + w * (1.0 / evidence.inverse - mu), bounds[0], bounds[1])
