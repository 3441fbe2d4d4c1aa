"""Leader adaptive trajectory tracking (SPEC 2; paper section 3.1, eqs. 30, 35, 37).

Three modes share one implementation:

``paper``
    The law as printed: constant k0. Its Lyapunov derivative contains ``-v_r y_e sin(alpha)``,
    which is positive whenever the reference drives backwards (v_r < 0), so the guarantee, and in
    practice the slip estimate, is lost on the paper's own reversing reference.
``adaptive`` (default)
    The reversible law derived below: the guarantee holds for both signs of v_r.
``fixed``
    The reversible law with no adaptation (mu_hat = 1): the non-adaptive baseline.

Derivation of the reversible law
--------------------------------
Replace the constant k0 in ``alpha = atan(k0 y_e / zeta1)`` by a smooth, time-varying gain

    kappa(t) = k0 tanh(v_r(t) / eps),        |kappa| <= k0 <= 1,

so that kappa has the sign of v_r. Every expression of SPEC 2 that contains k0 (zeta2, alpha, M0,
A, C) uses kappa instead; A > 0 and C > 0 still hold because they only need |kappa| <= 1.
Differentiating alpha now also yields the explicit term

    d alpha / d kappa * kappa' = (y_e zeta1 / zeta2^2) * kappa',
    kappa' = k0 (1 - tanh^2(v_r / eps)) v_r' / eps,

so Phi' gains that term, and the angular law cancels it as a feedforward:

    omega_d0 = (omega_r + M0 + K + zeta3 v_r phi0 y_e + k20 Phi) / C,   K = kappa' y_e zeta1 / zeta2^2.

With V1 = x_e^2/2 + y_e^2/2 + zeta3 the derivation of SPEC 2 then goes through unchanged and gives

    V1' = -k10 x_e^2 - v_r y_e sin(alpha) - k20 Phi^2 / zeta3.

Since sin(alpha) has the sign of kappa y_e, i.e. of v_r y_e, the middle term equals
``-|v_r| |y_e| |sin(alpha)| <= 0`` for either sign of v_r: V1' <= 0 always. The slip adaptation
(eq. 37) only depends on how v and omega enter V1' (through -A x_e v and -(Phi/zeta3) C omega),
which kappa does not change, so with V2 = V1 + sum_k (mu_k - mu_hat_k)^2 / (2 beta_k mu_k) the same
update law gives V2' = V1' <= 0. The price: near v_r = 0 the lateral correction fades (kappa -> 0),
which no smooth law can avoid for a unicycle whose reference stands still.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.adaptation import check_adaptation, update_slip_estimate
from formation_core.angles import (
    Real,
    RealResult,
    arctan,
    components,
    cos,
    real,
    sin,
    sinc,
    sqrt,
    stack_last,
    tanh,
    wrap_angle,
)

__all__ = ["LeaderCommand", "LeaderGains", "LeaderMode", "lateral_weight", "leader_law",
           "lyapunov_v2", "tracking_error", "update_slip_estimate"]


class LeaderMode(str, Enum):
    """Which leader law runs: ``adaptive`` (the reversible law, adapting), ``paper`` (the printed
    law, constant k0, adapting), ``fixed`` (the reversible law believing mu_hat = 1),
    ``paper_fixed`` (the printed law believing mu_hat = 1: the paper's non-adaptive baseline),
    ``open_loop`` (drive the reference's velocities, compensated by the initial slip estimate,
    with no tracking and no adaptation)."""

    ADAPTIVE = "adaptive"
    PAPER = "paper"
    FIXED = "fixed"
    PAPER_FIXED = "paper_fixed"
    OPEN_LOOP = "open_loop"


def adapts(mode: LeaderMode) -> bool:
    """Whether the mode updates its slip estimate."""
    return mode in (LeaderMode.ADAPTIVE, LeaderMode.PAPER)


def believes_unit_slip(mode: LeaderMode) -> bool:
    """Whether the mode's estimate is mu_hat = 1 (the non-adaptive baselines)."""
    return mode in (LeaderMode.FIXED, LeaderMode.PAPER_FIXED)


@dataclass(frozen=True)
class LeaderGains:
    """Gains of the leader law.

    k0 (float): 0 < k0 <= 1, weight of the lateral error in alpha.
    k10 (float) [1/s]: longitudinal gain.
    k20 (float) [1/s]: heading gain.
    adaptation_gain (tuple[float, float]): beta_1, beta_2 > 0 of the slip update (eq. 37).
    slip_bounds (tuple[float, float]): projection interval of mu_hat.
    reverse_smoothing_m_s (float) [m/s]: eps of kappa = k0 tanh(v_r / eps) (adaptive, fixed).
    """

    k0: float
    k10: float
    k20: float
    adaptation_gain: tuple[float, float]
    slip_bounds: tuple[float, float]
    reverse_smoothing_m_s: float

    def __post_init__(self) -> None:
        if not 0.0 < self.k0 <= 1.0:
            raise ValueError(f"k0 must be in (0, 1], got {self.k0!r}")
        for name in ("k10", "k20", "reverse_smoothing_m_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        check_adaptation(self.adaptation_gain, self.slip_bounds)


@dataclass(frozen=True)
class LeaderCommand:
    """Output of one evaluation of the leader law (arrays over a batch's leading dimensions).

    v_desired, omega_desired [m/s, rad/s]: the slip-free law (eq. 30 with kappa).
    slip_rate (2,) [1/s]: d mu_hat / dt of eq. 37 (zero in ``fixed`` mode); (..., 2) for a batch.
    kappa: the lateral weight used (k0 in ``paper`` mode).
    lyapunov_v1: V1 at this error.
    lyapunov_v1_rate: the slip-free V1' promised by the proof.
    """

    v_desired: RealResult
    omega_desired: RealResult
    slip_rate: NDArray[np.float64]
    kappa: RealResult
    lyapunov_v1: RealResult
    lyapunov_v1_rate: RealResult


def tracking_error(pose: ArrayLike, reference_pose: ArrayLike) -> NDArray[np.float64]:
    """(x_e, y_e, theta_e) of SPEC 2: the reference seen from the robot's body frame.

    Poses are (x, y, theta), or (..., 3) for a batch (leading dimensions broadcast).
    """
    x0, y0, th0 = components(pose)
    xr, yr, thr = components(reference_pose)
    c, s = cos(th0), sin(th0)
    dx, dy = xr - x0, yr - y0
    return stack_last(c * dx + s * dy, -s * dx + c * dy, wrap_angle(thr - th0))


def lateral_weight(
    v_r: Real, v_r_dot: Real, gains: LeaderGains, mode: LeaderMode
) -> tuple[RealResult, RealResult]:
    """kappa and kappa' for the mode: constant k0 as printed, k0 tanh(v_r/eps) otherwise."""
    if mode in (LeaderMode.PAPER, LeaderMode.PAPER_FIXED):
        return gains.k0, 0.0
    eps = gains.reverse_smoothing_m_s
    t = tanh(v_r / eps)
    return real(gains.k0 * t), real(gains.k0 * (1.0 - t * t) * v_r_dot / eps)


def leader_law(
    error: ArrayLike,
    v_r: Real,
    omega_r: Real,
    v_r_dot: Real,
    gains: LeaderGains,
    mode: LeaderMode,
    half_track_m: float,
) -> LeaderCommand:
    """Evaluate the leader law at tracking error ``error`` = (x_e, y_e, theta_e).

    v_r [m/s], omega_r [rad/s], v_r_dot [m/s^2] describe the reference; v_r_dot only matters in
    the reversible modes. ``half_track_m`` is R, needed by the per-wheel slip update. A batch
    passes errors (..., 3) and reference values that broadcast over the leading dimensions.
    """
    x, y, th = components(error)
    kappa, kappa_dot = lateral_weight(v_r, v_r_dot, gains, mode)
    zeta1 = sqrt(1.0 + x * x + y * y)
    zeta2_sq = 1.0 + x * x + (1.0 + kappa * kappa) * y * y
    alpha = arctan(kappa * y / zeta1)
    phi = th + alpha
    zeta3 = sqrt(1.0 + phi * phi)
    cos_th, sin_th = cos(th), sin(th)
    # phi0 = (sin th + sin alpha) / Phi = sinc(Phi/2) cos((th - alpha)/2): smooth through Phi = 0.
    phi0 = sinc(phi / (2.0 * np.pi)) * cos(0.5 * (th - alpha))
    m0 = kappa * v_r * (sin_th * (1.0 + x * x) - x * y * cos_th) / (zeta1 * zeta2_sq)
    alpha_explicit_rate = kappa_dot * y * zeta1 / zeta2_sq
    a_coef = 1.0 - kappa * y * phi / (zeta1 * zeta2_sq * zeta3)
    c_coef = 1.0 + kappa * zeta1 * x / zeta2_sq
    v_d = (v_r * cos_th + gains.k10 * x) / a_coef
    w_d = (
        omega_r + m0 + alpha_explicit_rate + zeta3 * v_r * phi0 * y + gains.k20 * phi
    ) / c_coef

    if not adapts(mode):
        slip_rate = np.zeros(np.shape(v_d) + (2,))
    else:
        big_r = half_track_m
        lin = a_coef * x
        ang = (phi / zeta3) * c_coef
        beta = np.asarray(gains.adaptation_gain, dtype=float)
        slip_rate = beta * stack_last(
            lin * (v_d - big_r * w_d) / 2.0 + ang * (w_d - v_d / big_r) / 2.0,
            lin * (v_d + big_r * w_d) / 2.0 + ang * (w_d + v_d / big_r) / 2.0,
        )
    v1 = 0.5 * x * x + 0.5 * y * y + zeta3
    v1_rate = -gains.k10 * x * x - v_r * y * sin(alpha) - gains.k20 * phi * phi / zeta3
    return LeaderCommand(
        v_desired=real(v_d),
        omega_desired=real(w_d),
        slip_rate=slip_rate,
        kappa=kappa,
        lyapunov_v1=real(v1),
        lyapunov_v1_rate=real(v1_rate),
    )


def lyapunov_v2(
    error: ArrayLike,
    kappa: Real,
    slip_estimate: ArrayLike,
    slip_true: ArrayLike,
    adaptation_gain: ArrayLike,
) -> RealResult:
    """V2 = x_e^2/2 + y_e^2/2 + zeta3 + sum_k (mu_k - mu_hat_k)^2 / (2 beta_k mu_k)."""
    x, y, th = components(error)
    alpha = arctan(kappa * y / sqrt(1.0 + x * x + y * y))
    phi = th + alpha
    mu = np.asarray(slip_true, dtype=float)
    tilde = mu - np.asarray(slip_estimate, dtype=float)
    beta = np.asarray(adaptation_gain, dtype=float)
    return real(0.5 * x * x + 0.5 * y * y + sqrt(1.0 + phi * phi)
                + np.sum(tilde * tilde / (2.0 * beta * mu), axis=-1))
