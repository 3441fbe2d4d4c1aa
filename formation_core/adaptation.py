"""Per-wheel slip adaptation shared by the leader and follower laws (SPEC 2 eq. 37, SPEC 4)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import components, cos, reals, sin, sinc, stack_last, wrap_angle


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
# ground at r u_k / mu_k, so over any stretch of time the wheel travel commanded at mu = 1,
# C_k = sum r u_k dt, and the ground travel of that wheel measured from the pose source,
# G_k = S -/+ R dtheta (S the distance along the path), satisfy C_k = mu_k G_k exactly while the
# slip is constant. Both are kept as sums with exponential forgetting (time constant tau), and the
# estimate takes a normalised-gradient step on the residual C_k - mu_hat_k G_k:
#
#     mu_hat_k += gamma G_k (C_k - mu_hat_k G_k) / (G_k^2 + g0^2)
#
# which, with the residual's C_k = mu_k G_k, is mu~_k -> mu~_k (1 - gamma G_k^2/(G_k^2 + g0^2)):
# for 0 < gamma <= 1 the error |mu_k - mu_hat_k| never grows, so V2 never grows from this term
# (docs/laws.md), and g0 [m] gates it off while the robot has not moved (no excitation).
# Pose increments are used, never the odometry's twist: a real robot's twist often comes from its
# encoders, which cannot see slip. The distance along the path of one control period is the
# displacement projected on the mid heading, over sinc(dtheta/2) (exact for an arc), so pose noise
# mostly cancels between consecutive periods instead of adding up.


@dataclass(frozen=True)
class IdentifierGains:
    """time_s (tau) [s] > 0: forgetting time of the travel sums; gain (gamma) in (0, 1]: the share
    of the residual taken per step; min_travel_m (g0) [m] > 0: wheel travel below which a wheel
    is not excited enough to learn from."""

    time_s: float
    gain: float
    min_travel_m: float

    def __post_init__(self) -> None:
        if not self.time_s > 0.0:
            raise ValueError(f"identification time_s must be > 0, got {self.time_s!r}")
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"identification gain must be in (0, 1], got {self.gain!r}")
        if not self.min_travel_m > 0.0:
            raise ValueError(f"identification min_travel_m must be > 0, got {self.min_travel_m!r}")


class SlipEvidence(NamedTuple):
    """What the identifier carries from one step to the next (arrays (..., k) over a batch)."""

    commanded: Any  # (..., 2) [m] forgetting sums of r u_k dt
    measured: Any  # (..., 2) [m] forgetting sums of the wheels' ground travel
    pose: Any  # (..., 3) the pose at the last step
    wheels: Any  # (..., 2) [rad/s] the wheel speeds commanded at the last step (held since)


def first_evidence(pose: ArrayLike, wheels: ArrayLike) -> SlipEvidence:
    """The evidence after a robot's first step: nothing travelled yet."""
    p, u = reals(pose), reals(wheels)
    zeros = u * 0.0
    return SlipEvidence(zeros, zeros, p, u)


def wheel_travel(previous: ArrayLike, pose: ArrayLike, half_track_m: float) -> Any:
    """Ground travel (left, right) [m] of the wheels between two poses one period apart, along
    the arc through both."""
    x0, y0, th0 = components(previous)
    x1, y1, th1 = components(pose)
    turn = wrap_angle(th1 - th0)
    mid = th0 + 0.5 * turn
    along = ((x1 - x0) * cos(mid) + (y1 - y0) * sin(mid)) / sinc(turn / (2.0 * np.pi))
    return stack_last(along - half_track_m * turn, along + half_track_m * turn)


def gather_evidence(evidence: SlipEvidence, pose: ArrayLike, dt_s: float, wheel_radius_m: float,
                    half_track_m: float, gains: IdentifierGains, counted: Any = True
                    ) -> tuple[Any, Any]:
    """The travel sums (commanded, measured) after one more period of ``dt_s``; where
    ``counted`` (per robot of a batch) does not hold, the period only decays them."""
    keep = float(np.exp(-dt_s / gains.time_s))
    commanded = (wheel_radius_m * dt_s) * evidence.wheels
    measured = wheel_travel(evidence.pose, pose, half_track_m)
    if counted is not True:
        mask = np.asanyarray(counted)[..., None]
        commanded, measured = np.where(mask, commanded, 0.0), np.where(mask, measured, 0.0)
    return keep * evidence.commanded + commanded, keep * evidence.measured + measured


def identified(slip_estimate: ArrayLike, commanded: ArrayLike, measured: ArrayLike,
               gains: IdentifierGains, bounds: tuple[float, float]) -> Any:
    """The estimate after the identifier's normalised-gradient step, projected on ``bounds``."""
    mu = reals(slip_estimate)
    g = reals(measured)
    residual = reals(commanded) - mu * g
    g0 = gains.min_travel_m
    return np.clip(mu + gains.gain * g * residual / (g * g + g0 * g0), bounds[0], bounds[1])
