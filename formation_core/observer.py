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

from collections.abc import Sequence
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from formation_core.angles import (
    FloatArray,
    Real,
    RealResult,
    clip_unit,
    components,
    cos,
    exp,
    is_batch,
    log,
    reals,
    select,
    sign,
    sin,
    stack_last,
    weighted_sum,
    wrap_angle,
)


class ObserverMode(str, Enum):
    """Which observer a follower runs (``observer_node`` parameter ``mode``; docs/observer.md).

    ``paper``: SPEC 3 as printed, inputs held over a step (integrated exactly).
    ``delay_aware``: every input carried from its stamp along its rates, rate feedforward; each
    observer steps at t_k from what was stamped t_{k-1}, so each hop adds a period of age.
    ``ordered`` (the default): the delay-aware law, answered in the graph's order within a tick:
    an observer at hop depth d steps at t_k from the estimates *of t_k* of its in-neighbours of
    depth < d (and the leader's odometry of t_k when pinned), and uses its other in-neighbours
    only while none of those is alive. The age of what every follower acts on is then that of
    the leader's odometry, whatever its depth (:func:`ordered_update`).
    """

    PAPER = "paper"
    DELAY_AWARE = "delay_aware"
    ORDERED = "ordered"


FRESH_TOLERANCE_S = 1e-9  # a sample stamped this close to a tick is of that tick


class Source(NamedTuple):
    """What an observer heard from one source for its step to t_k.

    weight (a_ij or a_i0); estimate: the latest usable (stamped t_k: fresh, of this tick, for an
    upstream source; else at or before t_{k-1}); previous: that source's sample one period
    before a fresh ``estimate`` (None: not heard; it is then carried back); upstream: whether the
    source is nearer the leader (:func:`formation_core.topology.hop_depths`)."""

    weight: float
    estimate: LeaderEstimate
    previous: LeaderEstimate | None = None
    upstream: bool = False


@dataclass(frozen=True)
class SampleLimits:
    """What an estimate of the leader's state can say, from the leader's kind and its sender's
    own earlier samples (the ordered observer's plausibility check, :func:`sample_problem`).

    max_speed_m_s, max_turn_rate_rad_s: |v|, |omega| the leader's wheels allow (r u_max and
    r u_max / R; inf: unknown), taken with ``margin`` (slip below 1, transients);
    tolerance_m, tolerance_rad: how far a sample's pose may stray from where its sender's
    previous sample and the two samples' own rates put it (the pose moves with a rate between
    the two ends' over the interval, up to the curvature of the path).
    """

    max_speed_m_s: float = math.inf
    max_turn_rate_rad_s: float = math.inf
    margin: float = 2.0
    tolerance_m: float = 0.05
    tolerance_rad: float = 0.1
    period_s: float = 0.0  # a sample carried this far along its rates stays within the speeds


def sample_problem(sample: LeaderEstimate, previous: LeaderEstimate | None,
                   limits: SampleLimits) -> str | None:
    """Why ``sample`` is not a sample its sender could give after ``previous`` (the last sample
    of the same sender that was taken; None: none recent), or None when it could.

    Refused: speeds no robot of the leader's kind reaches; a pose that jumped (each component of
    its change since ``previous`` outside what the rates at both ends, over the interval, allow,
    with the tolerance); a sample not later than ``previous``. A sender can then move its claim
    at most as fast as the leader could move, whatever stamps it claims: a relay in which the
    freshest sample wins is what this prevents (docs/observer.md, issue 26).
    """
    top_v, top_w = limits.margin * limits.max_speed_m_s, limits.margin * limits.max_turn_rate_rad_s
    if abs(sample.v) > top_v or math.hypot(*sample.pose_rate[:2]) > top_v:
        return f"speed {sample.v:.3g} m/s beyond the leader's {limits.max_speed_m_s:.3g} m/s"
    if abs(sample.omega) > top_w or abs(sample.pose_rate[2]) > top_w:
        return (f"turn rate {sample.omega:.3g} rad/s beyond the leader's "
                f"{limits.max_turn_rate_rad_s:.3g} rad/s")
    # carried over one period (what a receiver does with it), the speeds stay possible
    if (abs(sample.v) + limits.period_s * abs(sample.v_rate) > top_v
            or abs(sample.omega) + limits.period_s * abs(sample.omega_rate) > top_w):
        return (f"rates v' {sample.v_rate:.3g}, omega' {sample.omega_rate:.3g} take the leader "
                f"beyond its speeds within a period")
    if previous is None:
        return None
    h = sample.stamp_s - previous.stamp_s
    if h <= 0.0:
        return "not later than the sender's previous sample"
    # the rates turn between the ends: allow their own second-order term over the interval
    curving = 0.5 * h * h * max(abs(e.v * e.omega) + abs(e.v_rate) for e in (previous, sample))
    turning = 0.5 * h * h * max(abs(previous.omega_rate), abs(sample.omega_rate))
    for c, name, tol in ((0, "x", limits.tolerance_m + curving),
                         (1, "y", limits.tolerance_m + curving),
                         (2, "theta", limits.tolerance_rad + turning)):
        moved = sample.pose[c] - previous.pose[c]
        if c == 2:
            moved = float(wrap_angle(moved))
        a, b = h * previous.pose_rate[c], h * sample.pose_rate[c]
        if not min(a, b) - tol <= moved <= max(a, b) + tol:
            return (f"{name} moved {moved:.3g} in {h:.3g} s where its rates say "
                    f"{min(a, b):.3g} to {max(a, b):.3g}")
    return None


@dataclass(frozen=True)
class Gate:
    """How far an estimate of the leader's state may disagree with an observer's own
    prediction (:func:`disagreement_problem`).

    An established estimate predicts the leader's pose within ``gate_m`` / ``gate_rad`` and its
    speeds within ``gate_m_s`` / ``gate_rad_s``; while no source agrees with it, the prediction
    coasts and its pose can be wrong by the speed gates times the time coasted more, so the pose
    gates widen at those speeds. After ``hold_s`` with no source agreeing, the prediction is the
    one in doubt: the observer starts again from its sources (docs/observer.md)."""

    gate_m: float = 1.0
    gate_rad: float = 1.0
    gate_m_s: float = 2.0
    gate_rad_s: float = 2.0
    hold_s: float = 2.0


def disagreement_problem(sample: LeaderEstimate, own: LeaderEstimate, gate: Gate,
                         coasted_s: float = 0.0) -> str | None:
    """Why ``sample`` (a source's estimate, carried to ``own``'s stamp) cannot be the leader
    ``own`` predicts, having coasted ``coasted_s`` since a source last agreed; None: it can."""
    dx, dy = sample.pose[0] - own.pose[0], sample.pose[1] - own.pose[1]
    apart = math.hypot(dx, dy)
    reach_m = gate.gate_m + gate.gate_m_s * coasted_s
    if apart > reach_m:
        return f"{apart:.3g} m from this observer's prediction (gate {reach_m:.3g} m)"
    turned = abs(float(wrap_angle(sample.pose[2] - own.pose[2])))
    reach_rad = gate.gate_rad + gate.gate_rad_s * coasted_s
    if turned > reach_rad:
        return f"heading {turned:.3g} rad from this observer's prediction (gate {reach_rad:.3g})"
    if abs(sample.v - own.v) > gate.gate_m_s:
        return f"speed {sample.v - own.v:+.3g} m/s from this observer's (gate {gate.gate_m_s:.3g})"
    if abs(sample.omega - own.omega) > gate.gate_rad_s:
        return (f"turn rate {sample.omega - own.omega:+.3g} rad/s from this observer's "
                f"(gate {gate.gate_rad_s:.3g})")
    return None


def msr_keep(values: Sequence[float], f: int) -> list[bool]:
    """W-MSR's choice for one component (values relative to the observer's own, so 0 is its
    own value): the ``f`` largest values above 0 are dropped (all of them if fewer), and the
    ``f`` smallest below 0. What is kept then lies between the smallest and the largest of the
    correct values and the observer's own, whatever up to ``f`` faulty sources say (LeBlanc et
    al., "Resilient asymptotic consensus in robust networks", IEEE JSAC 2013)."""
    order = sorted(range(len(values)), key=lambda k: values[k])
    keep = [True] * len(values)
    below = [k for k in order if values[k] < 0.0][:f]
    above = [k for k in reversed(order) if values[k] > 0.0][:f]
    for k in below + above:
        keep[k] = False
    return keep


def msr_trimmed(own: LeaderEstimate, weights: Sequence[float], now: Sequence[LeaderEstimate],
                later: Sequence[LeaderEstimate], f: int
                ) -> tuple[float, LeaderEstimate, LeaderEstimate]:
    """The sources of one step reduced by W-MSR (:func:`msr_keep`, per component: x, y, theta,
    v, omega) to one source: each component the weighted mean of the values kept, at the step's
    start (``now``) and end (``later``), with its rates (the same sources kept for a component
    and its rate). Headings are differences from ``own``'s, wrapped. The source's weight is the
    least weight kept of any component (the speed errors decay with it). Needs ``len(now) >= 2 f + 1``: something is then kept of every component.

    The observer law depends on its sources only through their weighted means and their total
    weight (:func:`_update_components`), so this one source is exactly W-MSR's update."""
    x_i, y_i, th_i = own.pose

    def offsets(e: LeaderEstimate) -> tuple[float, ...]:
        return (e.pose[0] - x_i, e.pose[1] - y_i, float(wrap_angle(e.pose[2] - th_i)),
                e.v - own.v, e.omega - own.omega)

    rel = [offsets(e) for e in now]
    keeps = [msr_keep([r[c] for r in rel], f) for c in range(5)]
    kept_weight = [sum(w for w, k in zip(weights, keep, strict=True) if k) for keep in keeps]

    def mean(c: int, values: Sequence[float]) -> float:
        keep = keeps[c]
        return sum(w * x for w, x, k in zip(weights, values, keep, strict=True) if k) / kept_weight[c]

    def source(es: Sequence[LeaderEstimate], stamp_s: float) -> LeaderEstimate:
        heading = [float(wrap_angle(e.pose[2] - th_i)) for e in es]
        pose = (mean(0, [e.pose[0] for e in es]), mean(1, [e.pose[1] for e in es]),
                float(wrap_angle(th_i + mean(2, heading))))
        rate = tuple(mean(c, [e.pose_rate[c] for e in es]) for c in range(3))
        return LeaderEstimate(stamp_s, pose, (rate[0], rate[1], rate[2]),
                              mean(3, [e.v for e in es]), mean(3, [e.v_rate for e in es]),
                              mean(4, [e.omega for e in es]), mean(4, [e.omega_rate for e in es]))

    return min(kept_weight), source(now, now[0].stamp_s), source(later, later[0].stamp_s)


def ordered_weights(weights: FloatArray, upstream: Any, alive: Any) -> FloatArray:
    """The weights an ordered observer sums with: those of its upstream sources (``upstream``,
    source axis last) where any of them is ``alive``, else every alive source's (the
    delay-aware fallback when everything nearer the leader is silent). Zero where not alive."""
    w = np.where(alive, weights, 0.0)
    up = np.where(upstream, w, 0.0)
    any_up = (up > 0.0).any(axis=-1, keepdims=True)
    return np.where(any_up, up, w)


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


class EstimateArrays(NamedTuple):
    """Estimates (or leader states) as arrays, for one robot or a batch: pose (..., 3),
    pose_rate (..., 3), and v, v_rate, omega, omega_rate (...). A stack of sources has its source
    axis just before the last axis of the poses and last in the scalars."""

    pose: FloatArray
    pose_rate: FloatArray
    v: FloatArray
    v_rate: FloatArray
    omega: FloatArray
    omega_rate: FloatArray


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
        return pose_acceleration(self.arrays())

    def carried_to(self, t_s: float) -> LeaderEstimate:
        """This estimate carried to ``t_s``: second order in pose (with the unicycle's p''),
        first order in v and omega (their rates held)."""
        h = t_s - self.stamp_s
        if h == 0.0:
            return self
        (x, y, th), rate, v, v_rate, omega, omega_rate = carry_components(
            self.pose, self.pose_rate, self.v, self.v_rate, self.omega, self.omega_rate, h)
        return LeaderEstimate(t_s, (x, y, th), rate, v, v_rate, omega, omega_rate)

    def as_array(self) -> FloatArray:
        """(x, y, theta, v, omega)."""
        return np.array([*self.pose, self.v, self.omega])

    def arrays(self) -> EstimateArrays:
        """This estimate as :class:`EstimateArrays` (no leading dimensions)."""
        return EstimateArrays(np.asarray(self.pose), np.asarray(self.pose_rate), *(
            np.asarray(c) for c in (self.v, self.v_rate, self.omega, self.omega_rate)))

    @staticmethod
    def from_arrays(stamp_s: float, e: EstimateArrays) -> LeaderEstimate:
        """The estimate of arrays without leading dimensions (heading already wrapped)."""
        p, r = e.pose, e.pose_rate
        return LeaderEstimate(
            stamp_s, (float(p[0]), float(p[1]), float(p[2])),
            (float(r[0]), float(r[1]), float(r[2])), float(e.v), float(e.v_rate),
            float(e.omega), float(e.omega_rate),
        )


def stack_sources(estimates: Sequence[LeaderEstimate]) -> EstimateArrays:
    """Estimates stacked along a source axis."""
    return EstimateArrays(*(np.array([getattr(e, k) for e in estimates], dtype=float)
                            for k in EstimateArrays._fields))


def pose_acceleration(e: EstimateArrays) -> FloatArray:
    """p'' of a unicycle in state ``e``: (v' c - v w s, v' s + v w c, w'), shape (..., 3)."""
    heading = e.pose[..., 2]
    c, s = np.cos(heading), np.sin(heading)
    vw = e.v * e.omega
    return stack_last(e.v_rate * c - vw * s, e.v_rate * s + vw * c, e.omega_rate)


def carry(e: EstimateArrays, h: float) -> EstimateArrays:
    """Estimates carried forward by ``h`` [s]: second order in pose, first in v and omega.

    The heading of the pose is wrapped to (-pi, pi].
    """
    pose, rate, v, v_rate, omega, omega_rate = carry_components(
        components(e.pose), components(e.pose_rate), e.v, e.v_rate, e.omega, e.omega_rate, h)
    return EstimateArrays(stack_last(*pose), stack_last(*rate), v, v_rate, omega, omega_rate)


Triple = tuple[RealResult, RealResult, RealResult]


def carry_components(
    pose: Triple, rate: Triple, v: Real, v_rate: Real, omega: Real, omega_rate: Real, h: Real
) -> tuple[Triple, Triple, RealResult, RealResult, RealResult, RealResult]:
    """:func:`carry` by components: floats for one robot (no numpy per operation), arrays of
    one shape for a batch; the same operations in both, so the same bits."""
    x, y, th = pose
    rx, ry, rth = rate
    c, s = cos(th), sin(th)
    vw = v * omega
    ax, ay = v_rate * c - vw * s, v_rate * s + vw * c  # p'' of a unicycle (pose_acceleration)
    half_h2 = 0.5 * h * h
    return ((x + h * rx + half_h2 * ax, y + h * ry + half_h2 * ay,
             wrap_angle(th + h * rth + half_h2 * omega_rate)),
            (rx + h * ax, ry + h * ay, rth + h * omega_rate),
            v + h * v_rate, v_rate, omega + h * omega_rate, omega_rate)


def from_leader_state(
    stamp_s: float, pose: ArrayLike, v: float, omega: float, v_rate: float = 0.0,
    omega_rate: float = 0.0,
) -> LeaderEstimate:
    """The leader's own state (odometry) in estimate form: p' = (v cos th, v sin th, omega)."""
    x, y, th = components(pose)
    return LeaderEstimate(stamp_s, (x, y, th), (v * cos(th), v * sin(th), omega), v, v_rate,
                          omega, omega_rate)


def leader_state(pose: ArrayLike, v: Real, omega: Real, v_rate: Real, omega_rate: Real
                 ) -> EstimateArrays:
    """:func:`from_leader_state` on arrays (a batch of leaders): poses (..., 3)."""
    p = reals(pose)
    th = p[..., 2]
    return EstimateArrays(p, stack_last(v * np.cos(th), v * np.sin(th), omega), *(
        reals(c) for c in (v, v_rate, omega, omega_rate)))


def _per_robot(d: FloatArray) -> FloatArray:
    """``d`` ready to divide vectors (..., k): a batch's d (...) gains a last axis."""
    return d[..., None] if is_batch(d) else d


def _mean_pose(weights: FloatArray, poses: FloatArray, around: FloatArray,
               d: FloatArray) -> FloatArray:
    """Weighted mean pose of the sources (..., S, 3), headings averaged as wrapped differences
    from ``around`` (..., 3); ``d`` is the sum of the weights."""
    diff = poses - (around[..., None, :] if is_batch(d) else around)
    diff[..., 2] = wrap_angle(diff[..., 2])
    return around + weighted_sum(weights, diff, -2) / _per_robot(d)


def _mean(weights: FloatArray, values: FloatArray, d: FloatArray) -> FloatArray:
    """Weighted mean of scalars per source (..., S)."""
    return weighted_sum(weights, values, -1) / d


def _wrapped(pose: FloatArray) -> FloatArray:
    return stack_last(pose[..., 0], pose[..., 1], wrap_angle(pose[..., 2]))


def initial_estimate(heard: Sequence[tuple[float, LeaderEstimate]], t_s: float) -> LeaderEstimate:
    """A first estimate: the weighted mean of what is heard, carried to ``t_s``.

    Starting from the neighbours rather than from zero removes the initial transient that the
    paper's observer spends its first seconds on.
    """
    weights = np.array([w for w, _ in heard], dtype=float)
    now = [e.carried_to(t_s) for _, e in heard]
    return LeaderEstimate.from_arrays(
        t_s, initial_update(weights, stack_sources(now), np.asarray(now[0].pose)))


def initial_update(weights: FloatArray, now: EstimateArrays, around: FloatArray) -> EstimateArrays:
    """:func:`initial_estimate` on arrays: the weighted mean of sources already carried to the
    time of the estimate; headings are averaged around ``around`` (the first source's)."""
    d = weights.sum(axis=-1)
    pose = _mean_pose(weights, now.pose, around, d)
    return EstimateArrays(
        _wrapped(pose), weighted_sum(weights, now.pose_rate, -2) / _per_robot(d),
        _mean(weights, now.v, d), _mean(weights, now.v_rate, d), _mean(weights, now.omega, d),
        _mean(weights, now.omega_rate, d),
    )


def _decay_saturated(e0: Real, a: Real, b: float, d: Real, h: float) -> RealResult:
    """Exact solution at time h of e' = -a e - b sat(d e) (a > 0, b >= 0, d > 0) from e(0) = e0.

    Outside the band |d e| <= 1 the equation is affine, e' = -a e - b s (s = sign e), with
    e(t) = (e0 + b s / a) exp(-a t) - b s / a, until it enters the band; inside, it is linear,
    e(t) = e exp(-(a + b d) t). It never leaves the band once inside.
    """
    if h <= 0.0:
        return e0
    inside: Any = abs(cast(Any, d * e0)) <= 1.0
    linear = e0 * exp(-(a + b * d) * h)
    if inside.all() if is_batch(inside) else inside:
        return linear
    with np.errstate(divide="ignore", invalid="ignore"):  # a batch's rows inside the band
        s = sign(e0)
        offset = b * s / a
        edge = s / d  # where the trajectory enters the band
        # time to reach the edge: (e0 + offset) exp(-a t) - offset = edge
        t_edge = log((e0 + offset) / (edge + offset)) / a
        affine = (e0 + offset) * exp(-a * h) - offset
        entered = edge * exp(-(a + b * d) * (h - t_edge))
    return select(inside, linear, select(t_edge >= h, affine, entered))


def observer_step(
    estimate: LeaderEstimate,
    heard: Sequence[tuple[float, LeaderEstimate]],
    gains: ObserverGains,
    t_s: float,
    delay_aware: bool = True,
    tolerate: int = 0,
) -> LeaderEstimate:
    """Advance follower i's estimate from its stamp to ``t_s``.

    ``heard`` holds (weight a_ij or a_i0, estimate) for every in-neighbour that is alive (and the
    leader's state if pinned), each stamped at or before ``estimate.stamp_s``; they are carried
    forward along their rates over the step. With nothing heard the estimate coasts.

    ``delay_aware=False`` is the printed observer, still integrated exactly: inputs are held at
    their stamped values (no carry) and v, omega get no rate feedforward. It is the baseline of
    docs/observer.md.

    ``tolerate`` = F > 0 (delay-aware only): with at least 2F + 1 sources, the F most extreme
    values above and below the estimate's own are dropped per component first (W-MSR,
    :func:`msr_trimmed`).
    """
    t0 = estimate.stamp_s
    h = t_s - t0
    if h <= 0.0:
        return estimate
    if not heard:
        return estimate.carried_to(t_s)
    if not delay_aware:
        weights = np.array([w for w, _ in heard], dtype=float)
        return LeaderEstimate.from_arrays(t_s, printed_update(
            estimate.arrays(), weights, stack_sources([e for _, e in heard]), gains, h))
    # one robot: the law on floats, source by source (what observer_update does on arrays)
    now = [e.carried_to(t0) for _, e in heard]
    later = [e.carried_to(t_s) for _, e in heard]
    each = [float(w) for w, _ in heard]
    now, later, each = _resilient(estimate, each, now, later, tolerate)
    pose, rate, v, v_rate, omega, omega_rate = _update_components(
        estimate.pose, estimate.v, estimate.omega, each, _sum_in_order(each),
        [(e.pose, e.v, e.v_rate, e.omega, e.omega_rate) for e in now],
        [(e.pose, e.pose_rate) for e in later], gains, h)
    return LeaderEstimate(t_s, pose, rate, v, v_rate, omega, omega_rate)


def ordered_step(
    estimate: LeaderEstimate,
    sources: Sequence[Source],
    gains: ObserverGains,
    t_s: float,
    tolerate: int = 0,
) -> LeaderEstimate:
    """The ordered observer's step (:class:`ObserverMode`) from its stamp t_{k-1} to ``t_s`` = t_k.

    The sources summed are chosen by :func:`ordered_weights`. A fresh source (stamped ``t_s``) is
    taken as it is at the step's end and as its ``previous`` sample at the step's start (carried
    back along its rates when that is missing); any other is carried from its stamp, as in the
    delay-aware step. With nothing usable the estimate coasts. ``tolerate``: as in
    :func:`observer_step`, over the sources chosen.
    """
    t0 = estimate.stamp_s
    h = t_s - t0
    if h <= 0.0:
        return estimate
    alive = [s.weight > 0.0 for s in sources]
    weights = ordered_weights(np.array([s.weight for s in sources], dtype=float),
                              np.array([s.upstream for s in sources], dtype=bool),
                              np.array(alive, dtype=bool)) if sources else np.zeros(0)
    used = [(float(w), s) for w, s in zip(weights.tolist(), sources, strict=True) if w > 0.0]
    if not used:
        return estimate.carried_to(t_s)
    now, later = [], []
    for _, s in used:
        start, end = _ends(s, t0, t_s)
        now.append(start)
        later.append(end)
    each = [w for w, _ in used]
    now, later, each = _resilient(estimate, each, now, later, tolerate)
    pose, rate, v, v_rate, omega, omega_rate = _update_components(
        estimate.pose, estimate.v, estimate.omega, each, _sum_in_order(each),
        [(e.pose, e.v, e.v_rate, e.omega, e.omega_rate) for e in now],
        [(e.pose, e.pose_rate) for e in later], gains, h,
        [(e.v, e.v_rate, e.omega, e.omega_rate) for e in later])
    return LeaderEstimate(t_s, pose, rate, v, v_rate, omega, omega_rate)


def _resilient(own: LeaderEstimate, each: list[float], now: list[LeaderEstimate],
               later: list[LeaderEstimate], tolerate: int
               ) -> tuple[list[LeaderEstimate], list[LeaderEstimate], list[float]]:
    """The step's sources after W-MSR when ``tolerate`` = F > 0 and there are 2F + 1 of them;
    else as they are (an observer with fewer sources cannot outvote a faulty one)."""
    if tolerate <= 0 or len(now) < 2 * tolerate + 1:
        return now, later, each
    weight, start, end = msr_trimmed(own, each, now, later, tolerate)
    return [start], [end], [weight]


def is_fresh(e: LeaderEstimate, t_s: float) -> bool:
    """Whether ``e`` is of tick ``t_s`` (not older than it by the stamps' rounding)."""
    return e.stamp_s >= t_s - FRESH_TOLERANCE_S


def _ends(s: Source, t0: float, t_s: float) -> tuple[LeaderEstimate, LeaderEstimate]:
    """A source at the start and at the end of the step from ``t0`` to ``t_s``."""
    e = s.estimate
    if not is_fresh(e, t_s):
        return e.carried_to(t0), e.carried_to(t_s)
    before = s.previous
    if before is None or abs(before.stamp_s - t0) > FRESH_TOLERANCE_S:
        before = e.carried_to(t0)
    return before, e


def first_sources(sources: Sequence[Source]) -> list[tuple[float, LeaderEstimate]]:
    """What an ordered observer starts from (:func:`initial_estimate`): the sources
    :func:`ordered_weights` chooses, each as heard."""
    if not sources:
        return []
    weights = ordered_weights(np.array([s.weight for s in sources], dtype=float),
                              np.array([s.upstream for s in sources], dtype=bool),
                              np.array([s.weight > 0.0 for s in sources], dtype=bool))
    return [(float(w), s.estimate) for w, s in zip(weights.tolist(), sources, strict=True)
            if w > 0.0]


def observer_update(
    own: EstimateArrays,
    weights: FloatArray,
    now: EstimateArrays,
    later: EstimateArrays,
    gains: ObserverGains,
    h: float,
    ordered: bool = False,
) -> EstimateArrays:
    """:func:`observer_step` (delay-aware) on arrays: one step of ``h`` > 0 from estimates ``own``
    given the sources at the step's start (``now``) and carried to its end (``later``), with
    weights of the source axis last (zero for a source not heard).

    ``ordered``: :func:`ordered_step` on arrays (:func:`ordered_update`): ``later`` is then what
    the sources are at the step's end (fresh, or carried), speeds and their rates included."""
    sources = range(weights.shape[-1])
    pose, rate, v, v_rate, omega, omega_rate = _update_components(
        components(own.pose), own.v, own.omega, [weights[..., k] for k in sources],
        weights.sum(axis=-1),
        [(components(now.pose[..., k, :]), now.v[..., k], now.v_rate[..., k], now.omega[..., k],
          now.omega_rate[..., k]) for k in sources],
        [(components(later.pose[..., k, :]), components(later.pose_rate[..., k, :]))
         for k in sources], gains, h,
        [(later.v[..., k], later.v_rate[..., k], later.omega[..., k], later.omega_rate[..., k])
         for k in sources] if ordered else None)
    return EstimateArrays(stack_last(*pose), stack_last(*rate), v, v_rate, omega, omega_rate)


def ordered_update(own: EstimateArrays, weights: FloatArray, now: EstimateArrays,
                   later: EstimateArrays, gains: ObserverGains, h: float) -> EstimateArrays:
    """The ordered observer's step on arrays: ``now`` the sources at t_{k-1}, ``later`` at t_k
    (weights already chosen by :func:`ordered_weights`).

    With fresh sources this is exact consensus tracking: the pose's disagreement with the mean of
    its sources, p_i - pbar, is multiplied by exp(-Theta h) per step, and the speeds' disagreement
    e = v_i - vbar follows e' = -alpha d e - beta sat(d e) over the step, whatever the sources
    did in between (docs/observer.md)."""
    return observer_update(own, weights, now, later, gains, h, ordered=True)


def _sum_in_order(terms: Sequence[RealResult]) -> RealResult:
    """terms[0] + terms[1] + ..., added left to right (as a batch's weighted sums are)."""
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def _update_components(
    own_pose: Triple, own_v: Real, own_omega: Real, weights: Sequence[Real], d: Real,
    now: Sequence[tuple[Triple, Real, Real, Real, Real]],
    later: Sequence[tuple[Triple, Triple]], gains: ObserverGains, h: float,
    later_speeds: Sequence[tuple[Real, Real, Real, Real]] | None = None,
) -> tuple[Triple, Triple, RealResult, RealResult, RealResult, RealResult]:
    """:func:`observer_update` by components, source by source: floats for one robot, arrays
    of one shape for a batch (``now``: pose, v, v', omega, omega' of each source at the step's
    start; ``later``: pose and pose rate at its end; ``d`` the sum of the weights).
    ``later_speeds``: v, v', omega, omega' of each source at the step's end (the ordered
    observer's); without them the speeds are carried from ``now`` along their rates."""
    x_i, y_i, th_i = own_pose
    # weighted means, angles as wrapped differences around our own heading
    sx, sy, sth, sv, svr, sw, swr = (_sum_in_order(terms) for terms in zip(*(
        (w * (x - x_i), w * (y - y_i), w * wrap_angle(th - th_i), w * v, w * v_rate, w * omega,
         w * omega_rate)
        for w, ((x, y, th), v, v_rate, omega, omega_rate) in zip(weights, now, strict=True)), strict=True))
    bx, by, bth = x_i + sx / d, y_i + sy / d, th_i + sth / d
    v_bar, v_bar_rate, w_bar, w_bar_rate = sv / d, svr / d, sw / d, swr / d

    # where the (second-order carried) neighbour mean is at the end of the step
    ex, ey, eth, rx, ry, rth = (_sum_in_order(terms) for terms in zip(*(
        (w * (x - bx), w * (y - by), w * wrap_angle(th - bth), w * vx, w * vy, w * vth)
        for w, ((x, y, th), (vx, vy, vth)) in zip(weights, later, strict=True)), strict=True))
    decay = exp(-gains.theta * h)
    dx, dy, dth = x_i - bx, y_i - by, wrap_angle(th_i - bth)
    theta_decay = gains.theta * decay
    pose = (bx + ex / d + decay * dx, by + ey / d + decay * dy,
            wrap_angle(bth + eth / d + decay * dth))
    rate = (rx / d - theta_decay * dx, ry / d - theta_decay * dy, rth / d - theta_decay * dth)

    e_v = _decay_saturated(own_v - v_bar, gains.alpha1 * d, gains.beta1, d, h)
    e_w = _decay_saturated(own_omega - w_bar, gains.alpha2 * d, gains.beta2, d, h)
    if later_speeds is None:
        v_end, w_end = v_bar + h * v_bar_rate, w_bar + h * w_bar_rate
    else:  # the sources' own speeds at the step's end, and their rates there
        ev, evr, ew, ewr = (_sum_in_order(terms) for terms in zip(*(
            (w * v, w * v_rate, w * omega, w * omega_rate)
            for w, (v, v_rate, omega, omega_rate) in zip(weights, later_speeds, strict=True)),
            strict=True))
        v_end, v_bar_rate, w_end, w_bar_rate = ev / d, evr / d, ew / d, ewr / d
    v_rate = v_bar_rate - gains.alpha1 * d * e_v - gains.beta1 * clip_unit(d * e_v)
    w_rate = w_bar_rate - gains.alpha2 * d * e_w - gains.beta2 * clip_unit(d * e_w)
    return pose, rate, v_end + e_v, v_rate, w_end + e_w, w_rate


def printed_update(
    own: EstimateArrays,
    weights: FloatArray,
    heard: EstimateArrays,
    gains: ObserverGains,
    h: float,
) -> EstimateArrays:
    """SPEC 3 as printed with every input held over the step, integrated in closed form (the
    ``delay_aware=False`` step of :func:`observer_step`), on arrays."""
    d = weights.sum(axis=-1)
    p_i = own.pose
    p_bar = _mean_pose(weights, heard.pose, p_i, d)
    p_bar_rate = weighted_sum(weights, heard.pose_rate, -2) / _per_robot(d)
    decay = np.exp(-gains.theta * h)
    # e' = -Theta e + pbar' with pbar held: e(h) = e0 exp(-Theta h) + pbar'/Theta (1 - exp(-Theta h))
    e_p = p_i - p_bar
    e_p[..., 2] = wrap_angle(e_p[..., 2])
    e_end = e_p * decay + p_bar_rate / gains.theta * (1.0 - decay)
    pose = p_bar + e_end
    pose_rate = p_bar_rate - gains.theta * e_end
    v_bar = _mean(weights, heard.v, d)
    w_bar = _mean(weights, heard.omega, d)
    e_v = _decay_saturated(own.v - v_bar, gains.alpha1 * d, gains.beta1, d, h)
    e_w = _decay_saturated(own.omega - w_bar, gains.alpha2 * d, gains.beta2, d, h)
    v_rate = -gains.alpha1 * d * e_v - gains.beta1 * np.clip(d * e_v, -1, 1)
    w_rate = -gains.alpha2 * d * e_w - gains.beta2 * np.clip(d * e_w, -1, 1)
    return EstimateArrays(_wrapped(pose), pose_rate, v_bar + e_v, v_rate, w_bar + e_w, w_rate)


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
    poses = np.array([e.pose for _, e in heard], dtype=float)
    e_q = d * (p_i - _mean_pose(weights, poses, p_i, weights.sum()))  # sum_j a_ij (p_i - p_j)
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
