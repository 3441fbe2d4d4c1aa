"""Distributed observer of the leader's state (SPEC 3; paper section 3.2), delay-aware.

Follower i keeps an estimate psi_i = (p_i, v_i, omega_i) of the leader's state, p = (x, y, theta),
from its in-neighbours' estimates (and the leader's own state if it is pinned, a_i0 = 1):

    p_i'     = ( -Theta e_iq + sum_j a_ij p_j' + a_i0 p_0' ) / d_i,     d_i = sum_j a_ij + a_i0
    v_i'     = vbar_i' - alpha1 e_iv - beta1 sat(e_iv)
    omega_i' = wbar_i' - alpha2 e_iw - beta2 sat(e_iw)

with e_iq = sum_j a_ij (p_i - p_j) + a_i0 (p_i - p_0) = d_i (p_i - pbar_i) (pbar_i the weighted mean
of what i hears; angles as wrapped differences) and likewise e_iv = d_i (v_i - vbar_i).

Two things make it work at a node's rate, where the printed law does not:

1. **Exact integration.** Over one step the inputs i hears are carried forward linearly with their
   own rates, so the error e = p_i - pbar obeys e' = -Theta e exactly, and the velocity errors obey
   e' = -alpha d e - beta sat(d e): linear where |d e| <= 1, affine outside. Both are integrated in
   closed form. Explicit Euler at the paper's gains (alpha1 = 800) and 50 Hz has alpha d dt >= 16
   and diverges; the closed form is stable for any gain and step.
2. **Delay awareness.** Every published estimate is stamped and carries its rates (p', v', omega').
   A receiver carries it from its stamp to the time of use, so the one period of staleness each hop
   adds costs O(dt^2) instead of O(dt). The ``vbar'`` and ``wbar'`` feedforward terms (beyond the
   paper) are what makes that carry exact for ramps in v and omega.

Theta is a positive scalar times identity here (the paper's Theta_i = I3 is the default).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import wrap_angle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ObserverGains:
    """Observer gains (paper: Theta = I3, alpha1 = 800, beta1 = 20, alpha2 = 250, beta2 = 20)."""

    theta: float
    alpha1: float
    beta1: float
    alpha2: float
    beta2: float

    def __post_init__(self) -> None:
        for name in ("theta", "alpha1", "alpha2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("beta1", "beta2"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> ObserverGains:
        """From ``observer_node`` parameters (names as in defaults.yaml)."""
        return cls(float(p["theta"]), float(p["alpha1"]), float(p["beta1"]), float(p["alpha2"]),
                   float(p["beta2"]))


@dataclass(frozen=True)
class LeaderEstimate:
    """A stamped estimate of the leader's state with its time derivatives.

    pose (x [m], y [m], theta [rad]); pose_rate (world frame) [m/s, m/s, rad/s];
    v [m/s], v_rate [m/s^2]; omega [rad/s], omega_rate [rad/s^2]; stamp_s [s].
    """

    stamp_s: float
    pose: tuple[float, float, float]
    pose_rate: tuple[float, float, float]
    v: float
    v_rate: float
    omega: float
    omega_rate: float

    @property
    def pose_acceleration(self) -> FloatArray:
        """p'' of a unicycle at this state: (v' c - v w s, v' s + v w c, w') [m/s^2, rad/s^2]."""
        c, s = np.cos(self.pose[2]), np.sin(self.pose[2])
        vw = self.v * self.omega
        return np.array([self.v_rate * c - vw * s, self.v_rate * s + vw * c, self.omega_rate])

    def carried_to(self, t_s: float) -> LeaderEstimate:
        """This estimate carried to ``t_s``: second order in pose (with the unicycle's p''),
        first order in v and omega (their rates held)."""
        h = t_s - self.stamp_s
        if h == 0.0:
            return self
        acc = self.pose_acceleration
        p = np.asarray(self.pose) + h * np.asarray(self.pose_rate) + 0.5 * h * h * acc
        rate = np.asarray(self.pose_rate) + h * acc
        return LeaderEstimate(
            t_s, (float(p[0]), float(p[1]), float(wrap_angle(p[2]))),
            (float(rate[0]), float(rate[1]), float(rate[2])),
            self.v + h * self.v_rate, self.v_rate, self.omega + h * self.omega_rate,
            self.omega_rate,
        )

    def as_array(self) -> FloatArray:
        """(x, y, theta, v, omega)."""
        return np.array([*self.pose, self.v, self.omega])


def from_leader_state(
    stamp_s: float, pose: ArrayLike, v: float, omega: float, v_rate: float = 0.0,
    omega_rate: float = 0.0,
) -> LeaderEstimate:
    """The leader's own state (odometry) in estimate form: p' = (v cos th, v sin th, omega)."""
    x, y, th = (float(c) for c in np.asarray(pose, dtype=float))
    return LeaderEstimate(stamp_s, (x, y, th), (v * np.cos(th), v * np.sin(th), omega), v, v_rate,
                          omega, omega_rate)


def _mean_pose(weights: FloatArray, estimates: Sequence[LeaderEstimate],
               around: FloatArray) -> FloatArray:
    """Weighted mean pose, headings averaged as wrapped differences from ``around``."""
    diff = np.array([np.asarray(e.pose) - around for e in estimates])
    diff[:, 2] = wrap_angle(diff[:, 2])
    return around + weights @ diff / float(weights.sum())


def initial_estimate(heard: Sequence[tuple[float, LeaderEstimate]], t_s: float) -> LeaderEstimate:
    """A first estimate: the weighted mean of what is heard, carried to ``t_s``.

    Starting from the neighbours rather than from zero removes the initial transient that the
    paper's observer spends its first seconds on.
    """
    weights = np.array([w for w, _ in heard], dtype=float)
    d = float(weights.sum())
    now = [e.carried_to(t_s) for _, e in heard]
    pose = _mean_pose(weights, now, np.asarray(now[0].pose))
    rate = weights @ np.array([e.pose_rate for e in now]) / d
    mean = {k: float(weights @ np.array([getattr(e, k) for e in now]) / d)
            for k in ("v", "v_rate", "omega", "omega_rate")}
    return LeaderEstimate(
        t_s, (float(pose[0]), float(pose[1]), float(wrap_angle(pose[2]))),
        (float(rate[0]), float(rate[1]), float(rate[2])), mean["v"], mean["v_rate"],
        mean["omega"], mean["omega_rate"],
    )


def _decay_saturated(e0: float, a: float, b: float, d: float, h: float) -> float:
    """Exact solution at time h of e' = -a e - b sat(d e) (a > 0, b >= 0, d > 0) from e(0) = e0.

    Outside the band |d e| <= 1 the equation is affine, e' = -a e - b s (s = sign e), with
    e(t) = (e0 + b s / a) exp(-a t) - b s / a, until it enters the band; inside, it is linear,
    e(t) = e exp(-(a + b d) t). It never leaves the band once inside.
    """
    if h <= 0.0:
        return e0
    if abs(d * e0) <= 1.0:
        return e0 * np.exp(-(a + b * d) * h)
    s = np.sign(e0)
    offset = b * s / a
    edge = s / d  # where the trajectory enters the band
    # time to reach the edge: (e0 + offset) exp(-a t) - offset = edge
    t_edge = np.log((e0 + offset) / (edge + offset)) / a
    if t_edge >= h:
        return float((e0 + offset) * np.exp(-a * h) - offset)
    return float(edge * np.exp(-(a + b * d) * (h - t_edge)))


def observer_step(
    estimate: LeaderEstimate,
    heard: Sequence[tuple[float, LeaderEstimate]],
    gains: ObserverGains,
    t_s: float,
    delay_aware: bool = True,
) -> LeaderEstimate:
    """Advance follower i's estimate from its stamp to ``t_s``.

    ``heard`` holds (weight a_ij or a_i0, estimate) for every in-neighbour that is alive (and the
    leader's state if pinned), each stamped at or before ``estimate.stamp_s``; they are carried
    forward along their rates over the step. With nothing heard the estimate coasts.

    ``delay_aware=False`` is the printed observer, still integrated exactly: inputs are held at
    their stamped values (no carry) and v, omega get no rate feedforward. It is the baseline of
    docs/observer.md.
    """
    t0 = estimate.stamp_s
    h = t_s - t0
    if h <= 0.0:
        return estimate
    if not heard:
        return estimate.carried_to(t_s)
    if not delay_aware:
        return _printed_exact_step(estimate, heard, gains, t_s)
    weights = np.array([w for w, _ in heard], dtype=float)
    d = float(weights.sum())
    now = [e.carried_to(t0) for _, e in heard]
    p_i = np.asarray(estimate.pose)
    # weighted means, angles as wrapped differences around our own heading
    p_bar = _mean_pose(weights, now, p_i)
    v_bar = float(weights @ np.array([e.v for e in now]) / d)
    v_bar_rate = float(weights @ np.array([e.v_rate for e in now]) / d)
    w_bar = float(weights @ np.array([e.omega for e in now]) / d)
    w_bar_rate = float(weights @ np.array([e.omega_rate for e in now]) / d)

    # where the (second-order carried) neighbour mean is at the end of the step
    later = [e.carried_to(t_s) for _, e in heard]
    p_bar_end = _mean_pose(weights, later, p_bar)
    p_bar_rate_end = weights @ np.array([e.pose_rate for e in later]) / d
    decay = np.exp(-gains.theta * h)
    e_p = p_i - p_bar
    e_p[2] = wrap_angle(e_p[2])
    pose = p_bar_end + decay * e_p
    pose_rate = p_bar_rate_end - gains.theta * decay * e_p

    e_v = _decay_saturated(estimate.v - v_bar, gains.alpha1 * d, gains.beta1, d, h)
    e_w = _decay_saturated(estimate.omega - w_bar, gains.alpha2 * d, gains.beta2, d, h)
    v_rate = v_bar_rate - gains.alpha1 * d * e_v - gains.beta1 * float(np.clip(d * e_v, -1, 1))
    w_rate = w_bar_rate - gains.alpha2 * d * e_w - gains.beta2 * float(np.clip(d * e_w, -1, 1))
    return LeaderEstimate(
        t_s, (float(pose[0]), float(pose[1]), float(wrap_angle(pose[2]))),
        (float(pose_rate[0]), float(pose_rate[1]), float(pose_rate[2])),
        v_bar + h * v_bar_rate + e_v, v_rate, w_bar + h * w_bar_rate + e_w, w_rate,
    )


def _printed_exact_step(
    estimate: LeaderEstimate,
    heard: Sequence[tuple[float, LeaderEstimate]],
    gains: ObserverGains,
    t_s: float,
) -> LeaderEstimate:
    """SPEC 3 as printed with every input held over the step, integrated in closed form."""
    h = t_s - estimate.stamp_s
    weights = np.array([w for w, _ in heard], dtype=float)
    d = float(weights.sum())
    p_i = np.asarray(estimate.pose)
    p_bar = _mean_pose(weights, [e for _, e in heard], p_i)
    p_bar_rate = weights @ np.array([e.pose_rate for _, e in heard]) / d
    decay = np.exp(-gains.theta * h)
    # e' = -Theta e + pbar' with pbar held: e(h) = e0 exp(-Theta h) + pbar'/Theta (1 - exp(-Theta h))
    e_p = p_i - p_bar
    e_p[2] = wrap_angle(e_p[2])
    e_end = e_p * decay + p_bar_rate / gains.theta * (1.0 - decay)
    pose = p_bar + e_end
    pose_rate = p_bar_rate - gains.theta * e_end
    v_bar = float(weights @ np.array([e.v for _, e in heard]) / d)
    w_bar = float(weights @ np.array([e.omega for _, e in heard]) / d)
    e_v = _decay_saturated(estimate.v - v_bar, gains.alpha1 * d, gains.beta1, d, h)
    e_w = _decay_saturated(estimate.omega - w_bar, gains.alpha2 * d, gains.beta2, d, h)
    v_rate = -gains.alpha1 * d * e_v - gains.beta1 * float(np.clip(d * e_v, -1, 1))
    w_rate = -gains.alpha2 * d * e_w - gains.beta2 * float(np.clip(d * e_w, -1, 1))
    return LeaderEstimate(
        t_s, (float(pose[0]), float(pose[1]), float(wrap_angle(pose[2]))),
        (float(pose_rate[0]), float(pose_rate[1]), float(pose_rate[2])),
        v_bar + e_v, v_rate, w_bar + e_w, w_rate,
    )


def euler_step_printed(
    estimate: LeaderEstimate,
    heard: Sequence[tuple[float, LeaderEstimate]],
    gains: ObserverGains,
    t_s: float,
) -> LeaderEstimate:
    """The printed observer (no v/omega feedforward, no carry) under explicit Euler.

    Kept only as the baseline that shows why :func:`observer_step` exists.
    """
    h = t_s - estimate.stamp_s
    weights = np.array([w for w, _ in heard], dtype=float)
    d = float(weights.sum())
    p_i = np.asarray(estimate.pose)
    e_q = d * (p_i - _mean_pose(weights, [e for _, e in heard], p_i))  # sum_j a_ij (p_i - p_j)
    p_rate = (-gains.theta * e_q + weights @ np.array([e.pose_rate for _, e in heard])) / d
    e_v = float(d * estimate.v - weights @ np.array([e.v for _, e in heard]))
    e_w = float(d * estimate.omega - weights @ np.array([e.omega for _, e in heard]))
    v_rate = -gains.alpha1 * e_v - gains.beta1 * float(np.clip(e_v, -1, 1))
    w_rate = -gains.alpha2 * e_w - gains.beta2 * float(np.clip(e_w, -1, 1))
    pose = p_i + h * p_rate
    return LeaderEstimate(
        t_s, (float(pose[0]), float(pose[1]), float(wrap_angle(pose[2]))),
        (float(p_rate[0]), float(p_rate[1]), float(p_rate[2])),
        estimate.v + h * v_rate, v_rate, estimate.omega + h * w_rate, w_rate,
    )
