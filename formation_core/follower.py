"""Follower formation control with per-wheel slip adaptation (SPEC 4; paper section 3.3).

Follower i drives to the formation target built from its observer's estimate of the leader
(p_hat, v_hat, omega_hat) and its offset Delta_i. With the target pose (x_t, y_t, theta_t) moving
like a unicycle at (v_t, omega_t) and the error in the follower's body frame

    x_e, y_e = R(-theta_i) (p_t - p_i),   theta_e = wrap(theta_t - theta_i),
    zeta = sqrt(1 + x_e^2 + y_e^2),

the law is

    v_d     = v_t cos(theta_e) + k1 x_e
    omega_d = omega_t + k2 v_t y_e / zeta + k2 k3 sin(theta_e)

and V_i = zeta - 1 + (2/k2) sin^2(theta_e / 2) gives V_i' = -k1 x_e^2 / zeta - k3 sin^2(theta_e)
for either sign of v_t. **[reading]** The paper gives no slip update for the followers; the one
here is derived from V_i as the leader's is from V1 (v and omega enter V_i' through
-(x_e/zeta) v and -(sin(theta_e)/k2) omega):

    mu_hat_1' = beta_1 [ (x_e/zeta) (v_d - R omega_d)/2 + (sin(theta_e)/k2) (omega_d - v_d/R)/2 ]
    mu_hat_2' = beta_2 [ (x_e/zeta) (v_d + R omega_d)/2 + (sin(theta_e)/k2) (omega_d + v_d/R)/2 ]

so that V_i + sum_k (mu_k - mu_hat_k)^2 / (2 beta_k mu_k) has the same derivative as V_i.

Offsets: in the paper they are fixed in the world (``world`` frame: the target is p_hat + Delta and
moves exactly like the leader). In the ``leader`` frame (beyond the paper) the offset turns with
the leader, p_t = p_hat + R(theta_hat) Delta; the target then moves at
p_t' = v_hat e(theta_hat) + omega_hat J R(theta_hat) Delta, which is tracked as a unicycle whose
heading is the direction of p_t' (the one closer to theta_hat) and whose turn rate is the rate of
that direction, from p_t''. Near a standstill of the target the leader's own heading is used.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.adaptation import check_adaptation
from formation_core.angles import (
    Real,
    RealResult,
    arctan2,
    components,
    cos,
    dot_last,
    real,
    select,
    sin,
    sqrt,
    stack_last,
    wrap_angle,
)
from formation_core.observer import LeaderEstimate

STANDSTILL_M_S = 1e-3  # below this target speed the leader-frame target keeps the leader heading
# the leader-frame slot's turn rate is the path's curvature rate (v x a) / |v|^2, which is
# unbounded as the slot stops; below about this speed it blends into the leader's own rate:
# (v x a + V0^2 omega) / (|v|^2 + V0^2), at most |a| / (2 V0) + |omega| (1 % off at 0.5 m/s)
SLOT_TURN_SPEED_M_S = 0.05


class FollowerMode(str, Enum):
    ADAPTIVE = "adaptive"
    FIXED = "fixed"


class OffsetFrame(str, Enum):
    WORLD = "world"
    LEADER = "leader"


@dataclass(frozen=True)
class FollowerGains:
    """k1 [1/s], k2, k3 > 0 (paper: 0.9, 1.6, 5); adaptation_gain (beta_1, beta_2); slip_bounds;
    k3_min (beyond the paper): with 0 < k3_min < k3 the heading gain is scheduled on the target's
    speed (:func:`heading_gain`); None or k3_min >= k3: the constant k3 of the paper."""

    k1: float
    k2: float
    k3: float
    adaptation_gain: tuple[float, float]
    slip_bounds: tuple[float, float]
    k3_min: float | None = None

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.k3_min is not None and not self.k3_min > 0.0:
            raise ValueError(f"k3_min must be > 0, got {self.k3_min!r}")
        check_adaptation(self.adaptation_gain, self.slip_bounds)


def heading_gain(v_target: Real, gains: FollowerGains) -> RealResult:
    """k3 at target speed v_t: 2 |v_t| / sqrt(k2) within [k3_min, k3] (beyond the paper).

    Linearised about the target, y_e' = v_t theta_e and theta_e' = -k2 v_t y_e - k2 k3 theta_e:
    the lateral mode decays at about v_t^2 / k3, so the paper's constant k3 = 5 leaves a 0.2 m
    lateral offset behind a 0.4 m/s target for some 30 s. At k3 = 2 |v_t| / sqrt(k2) both modes
    are critically damped and decay at sqrt(k2) |v_t|. V_i' = -k1 x_e^2 / zeta - k3 sin^2 theta_e
    holds for any k3(t) >= 0 (V_i does not contain k3), so the argument is unchanged.
    """
    if gains.k3_min is None or gains.k3_min >= gains.k3:
        return gains.k3
    critical = (2.0 / np.sqrt(gains.k2)) * abs(v_target)
    return real(np.clip(critical, gains.k3_min, gains.k3))


@dataclass(frozen=True)
class FormationTarget:
    """Where follower i should be: pose (x, y, theta) moving at (v, omega)."""

    pose: tuple[float, float, float]
    v: float
    omega: float
    offset_world: tuple[float, float]  # the offset actually applied, in the world frame


@dataclass(frozen=True)
class FollowerCommand:
    """Output of the follower law (arrays over a batch's leading dimensions)."""

    v_desired: RealResult
    omega_desired: RealResult
    slip_rate: NDArray[np.float64]
    lyapunov: RealResult
    lyapunov_rate: RealResult


def formation_target(
    estimate: LeaderEstimate, offset: ArrayLike, frame: OffsetFrame = OffsetFrame.WORLD
) -> FormationTarget:
    """The target of a follower with ``offset`` (dx, dy) [m] from the estimated leader."""
    dx, dy = components(offset)
    x, y, th, v, w, ox, oy = target_of(*estimate.pose, estimate.v, estimate.omega, estimate.v_rate,
                                       estimate.omega_rate, dx, dy, frame)
    return FormationTarget((float(x), float(y), float(th)), float(v), float(w), (float(ox), float(oy)))


def target_of(
    x: Real, y: Real, th: Real, v: Real, omega: Real, v_rate: Real, omega_rate: Real,
    dx: Real, dy: Real, frame: OffsetFrame,
) -> tuple[RealResult, ...]:
    """:func:`formation_target` on arrays (a batch) or floats: from the estimated leader state
    (x, y, theta, v, omega and the rates of v and omega) and the offset (dx, dy), the target
    (x_t, y_t, theta_t, v_t, omega_t) and the offset applied in the world frame."""
    if frame is OffsetFrame.WORLD:
        return x + dx, y + dy, th, v, omega, dx, dy
    c, s = cos(th), sin(th)
    rx, ry = c * dx - s * dy, s * dx + c * dy  # R(theta) Delta
    w = omega
    # p_t' and p_t'' of the rigidly attached point
    vel_x, vel_y = v * c + w * (-ry), v * s + w * rx
    acc_x = v_rate * c + v * w * (-s) + omega_rate * (-ry) - w * w * rx
    acc_y = v_rate * s + v * w * c + omega_rate * rx - w * w * ry
    speed_sq = dot_last(stack_last(vel_x, vel_y), stack_last(vel_x, vel_y))
    standstill = speed_sq < STANDSTILL_M_S**2
    direction = arctan2(vel_y, vel_x)
    # moving backwards: keep facing like the leader
    backwards: Any = abs(cast(Any, wrap_angle(direction - th))) > np.pi / 2
    direction = select(backwards, wrap_angle(direction + np.pi), direction)
    sign = select(backwards, -1.0, 1.0)
    v0_sq = SLOT_TURN_SPEED_M_S * SLOT_TURN_SPEED_M_S
    turn = (vel_x * acc_y - vel_y * acc_x + v0_sq * w) / (speed_sq + v0_sq)
    return (x + rx, y + ry, select(standstill, th, direction),
            select(standstill, 0.0, sign * sqrt(speed_sq)), select(standstill, w, turn), rx, ry)


def follower_law(
    error: ArrayLike,
    v_target: Real,
    omega_target: Real,
    gains: FollowerGains,
    mode: FollowerMode,
    half_track_m: float,
) -> FollowerCommand:
    """Evaluate the follower law at error (x_e, y_e, theta_e) for a target moving at (v, omega).

    A batch passes errors (..., 3) and target velocities of shape (...).
    """
    x, y, th = components(error)
    zeta = sqrt(1.0 + x * x + y * y)
    sin_th = sin(th)
    v_d = v_target * cos(th) + gains.k1 * x
    k3 = heading_gain(v_target, gains)
    w_d = omega_target + gains.k2 * v_target * y / zeta + gains.k2 * k3 * sin_th
    if mode is FollowerMode.FIXED:
        slip_rate = np.zeros(np.shape(v_d) + (2,))
    else:
        big_r = half_track_m
        lin, ang = x / zeta, sin_th / gains.k2
        beta = np.asarray(gains.adaptation_gain, dtype=float)
        slip_rate = beta * stack_last(
            lin * (v_d - big_r * w_d) / 2.0 + ang * (w_d - v_d / big_r) / 2.0,
            lin * (v_d + big_r * w_d) / 2.0 + ang * (w_d + v_d / big_r) / 2.0,
        )
    lyap = zeta - 1.0 + (2.0 / gains.k2) * sin(0.5 * th) ** 2
    lyap_rate = -gains.k1 * x * x / zeta - k3 * sin_th * sin_th
    return FollowerCommand(real(v_d), real(w_d), slip_rate, real(lyap), real(lyap_rate))
