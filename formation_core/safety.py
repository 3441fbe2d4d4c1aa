"""A safety filter between unicycles: a control barrier function (CBF) on look-ahead points.

Robot i's look-ahead point ``q_i = p_i + l (cos th_i, sin th_i)`` moves like a single integrator,

    q_i' = u_i = R(th_i) (v_i, l omega_i),     v_i = e_i . u_i,   omega_i = (e_i^perp . u_i) / l,

with ``e_i = (cos th_i, sin th_i)``, so every planar velocity of q_i is one (v, omega) and back.
For each neighbour j within the sensing radius, with ``D = d + 2 l`` (the centres are at most 2 l
closer than the look-ahead points, so ``h_ij >= 0`` keeps ``|p_i - p_j| >= d``):

    h_ij = |q_i - q_j|^2 - D^2,    a_ij = 2 (q_i - q_j),    h_ij' = a_ij . (u_i - u_j).

The pair condition ``h_ij' >= -gamma h_ij`` keeps ``h_ij >= 0`` for all time. It is split between
the two robots (each runs this filter on the same odometry), in the frame of a velocity ``w`` that
both know, the frame robot's (the leader's) centre velocity:

    robot i:  a_ij . (u_i - w) >= -gamma h_ij / 2,     robot j:  a_ji . (u_j - w) >= -gamma h_ij / 2.

Their sum is the pair condition whatever ``w`` is. ``u_i = w`` meets every constraint of robot i
while every ``h_ij >= 0``, so the filter is always feasible; and robots that hold a formation
translating at ``w`` are not slowed by it (with ``w = 0``, the usual split, a robot behind
another in a moving formation would be). A neighbour that runs no filter (``cooperative=False``)
is avoided by robot i alone, assuming its measured look-ahead velocity ``u_j`` holds over the step:
``a_ij . (u_i - u_j) >= -gamma h_ij``.

The filter is the quadratic programme ``min |u - u_nom|^2 s.t. A u >= b``, solved exactly: in the
plane the optimum is ``u_nom``, a projection onto one constraint line or the corner of two, so the
cheapest feasible point among those candidates is the optimum (no solver, no iteration). When no
constraint is violated by ``u_nom`` the nominal command comes back bit for bit.

Discrete time: commands are held over a period ``dt``. For exact single integrators
``h_{k+1} = h_k + dt a.(u_i - u_j) + dt^2 |u_i - u_j|^2 >= (1 - gamma dt) h_k``, so ``h`` stays
non-negative when ``gamma dt <= 1``. A unicycle's look-ahead point turns its velocity by
``phi = omega dt`` over the step: its displacement is ``dt s(phi) R(phi/2) u`` with
``s = sin(phi/2)/(phi/2)``, off the straight step by at most ``dt |u| |phi| / 2``
(:func:`step_deviation_bound`); :func:`separation_tolerance` turns that into the bound on how far
below ``d`` the sampled distance can get.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import FloatArray
from formation_core.kinematics import (
    WheelGeometry,
    body_to_wheels,
    compensated_twist,
    wheels_to_body,
)

_FEASIBILITY_RTOL = 1e-12  # relative rounding allowed in a constraint's slack


class SafetyError(ValueError):
    """A meaningless safety filter parameter or input."""


@dataclass(frozen=True)
class SafetyParams:
    """Parameters of the filter.

    min_separation_m (float) [m]: d, the least distance between two robots' centres.
    lookahead_m (float) [m]: l, how far ahead of the centre the controlled point is.
    gamma (float) [1/s]: the CBF rate: h' >= -gamma h (at most the control rate).
    sensing_radius_m (float) [m]: neighbours farther (centre to centre) are not constrained;
        must exceed d + 2 l (the look-ahead separation D).
    keep_right (float) [1]: deadlock breaking. When ``u_nom`` violates constraints, their total
        violation (m/s of approach removed by filtered neighbours, at most |u_nom|) times
        ``keep_right`` is added to ``u_nom`` at right angles to its right before the
        projection: two robots meeting head-on pass each other on the right instead of stopping
        nose to nose, and a ring of robots all bound for its centre turns into a roundabout.
        0: the plain projection. Safety does not depend on it (the constraints are the same),
        only liveness.
    """

    min_separation_m: float = 0.3
    lookahead_m: float = 0.05
    gamma: float = 5.0
    sensing_radius_m: float = 2.0
    keep_right: float = 1.0

    def __post_init__(self) -> None:
        for name in ("min_separation_m", "lookahead_m", "gamma", "sensing_radius_m", "keep_right"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (np.isfinite(value) and (value > 0.0 or name == "keep_right" and value == 0.0)):
                what = ">= 0" if name == "keep_right" else "> 0"
                raise SafetyError(f"{name} must be a finite number {what}, got {value!r}")
        if not self.sensing_radius_m > self.lookahead_separation_m:
            raise SafetyError(
                f"sensing_radius_m must exceed min_separation_m + 2 lookahead_m = "
                f"{self.lookahead_separation_m:g}, got {self.sensing_radius_m!r}")

    @property
    def lookahead_separation_m(self) -> float:
        """D = d + 2 l: the separation the look-ahead points keep."""
        return self.min_separation_m + 2.0 * self.lookahead_m

    def check_rate(self, rate_hz: float) -> None:
        """Raise :class:`SafetyError` unless ``gamma <= rate_hz`` (gamma dt <= 1, which the
        discrete-time guarantee needs)."""
        if self.gamma > rate_hz:
            raise SafetyError(f"gamma must be <= the control rate {rate_hz:g} Hz (gamma dt <= 1), "
                              f"got {self.gamma!r}")


@dataclass(frozen=True)
class Neighbour:
    """What robot i senses of robot j: its pose (x [m], y [m], theta [rad]), its measured body
    velocity (v [m/s], omega [rad/s]), and whether j runs this filter too."""

    pose: tuple[float, float, float]
    v: float = 0.0
    omega: float = 0.0
    cooperative: bool = True


@dataclass(frozen=True)
class FilterResult:
    """The filtered command and what the filter did.

    v, omega: the command [m/s, rad/s] (the nominal one, unchanged, when ``violated == 0``).
    violated: how many constraints the nominal command violates (the filter acts iff > 0).
    active: how many constraints bind at the answer (0, 1 or 2; 0 with ``violated > 0`` when the
        keep-right turn alone made the command safe).
    correction_m_s: |u - u_nom| of the look-ahead point.
    min_distance_m: centre distance to the nearest neighbour given (inf without neighbours).
    feasible: False when no command met every constraint (only possible with some h < 0 or an
        uncooperative neighbour): the constraints were then relaxed by the least common amount.
    constraints: how many neighbours were within the sensing radius.
    """

    v: float
    omega: float
    violated: int
    active: int
    correction_m_s: float
    min_distance_m: float
    feasible: bool
    constraints: int


def heading(theta: float) -> FloatArray:
    return np.array([np.cos(theta), np.sin(theta)])


def lookahead_point(pose: ArrayLike, lookahead_m: float) -> FloatArray:
    """q = p + l e(theta) of a pose (x, y, theta)."""
    x, y, theta = (float(c) for c in np.asarray(pose, dtype=float))
    return np.array([x, y]) + lookahead_m * heading(theta)


def lookahead_velocity(theta: float, v: float, omega: float, lookahead_m: float) -> FloatArray:
    """u = q' = v e(theta) + l omega e(theta)^perp."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * v - s * lookahead_m * omega, s * v + c * lookahead_m * omega])


def body_velocity(theta: float, u: ArrayLike, lookahead_m: float) -> tuple[float, float]:
    """(v, omega) that move the look-ahead point at ``u``: the inverse of
    :func:`lookahead_velocity`."""
    ux, uy = (float(c) for c in np.asarray(u, dtype=float))
    c, s = np.cos(theta), np.sin(theta)
    return float(c * ux + s * uy), float((-s * ux + c * uy) / lookahead_m)


def frame_velocity(pose: ArrayLike, v: float) -> FloatArray:
    """The centre velocity v e(theta) of the frame robot: the common ``w`` of the split."""
    return float(v) * heading(float(np.asarray(pose, dtype=float)[2]))


def constraints(
    pose: ArrayLike, neighbours: Sequence[Neighbour], frame: ArrayLike, params: SafetyParams
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """The half-planes ``A u >= b`` on robot i's look-ahead velocity, one per neighbour within the
    sensing radius (centre to centre), those neighbours' h values and which of them cooperate:
    (A (m, 2), b (m,), h (m,), cooperative (m,))."""
    ahead, big_d = params.lookahead_m, params.lookahead_separation_m
    p = np.asarray(pose, dtype=float)
    others = np.reshape(np.array([n.pose for n in neighbours], dtype=float), (-1, 3))
    near = np.hypot(others[:, 0] - p[0], others[:, 1] - p[1]) <= params.sensing_radius_m
    others = others[near]
    chosen = [n for n, keep in zip(neighbours, near, strict=True) if keep]
    q_others = others[:, :2] + ahead * np.column_stack([np.cos(others[:, 2]), np.sin(others[:, 2])])
    delta = lookahead_point(p, ahead) - q_others
    h = np.einsum("ij,ij->i", delta, delta) - big_d * big_d
    A = 2.0 * delta
    # the velocity each constraint is relative to: the common frame's (cooperative, half the
    # margin each) or the neighbour's own (it does not filter: all the margin is ours)
    w = np.asarray(frame, dtype=float)
    relative = np.array([w if n.cooperative else lookahead_velocity(n.pose[2], n.v, n.omega, ahead)
                         for n in chosen], dtype=float).reshape(-1, 2)
    cooperative = np.array([n.cooperative for n in chosen], dtype=bool)
    share = np.where(cooperative, 0.5, 1.0)
    b = -share * params.gamma * h + np.einsum("ij,ij->i", A, relative)
    return A, b, h, cooperative


def project(u_nom: ArrayLike, A: ArrayLike, b: ArrayLike) -> tuple[FloatArray, tuple[int, ...], bool]:
    """Exact solution of ``min |u - u_nom|^2 s.t. A u >= b`` in the plane.

    Returns (u, indices of the constraints that bind, feasible). ``u_nom`` itself (the same
    object) when it is feasible. When no point is feasible every constraint is relaxed by the
    least common amount of its normalised slack (``A_k u >= b_k - s |A_k|``, s minimal), and the
    relaxed programme is solved (``feasible`` is then False).
    """
    u0 = np.asarray(u_nom, dtype=float)
    A = np.reshape(np.asarray(A, dtype=float), (-1, 2))
    b = np.asarray(b, dtype=float).reshape(-1)
    if len(b) and not np.all(np.einsum("ij,ij->i", A, A) > 0.0):
        raise SafetyError("a constraint with a zero normal (two look-ahead points coincide)")
    if len(b) == 0 or _feasible(A, b, u0[None, :])[0]:
        return u0, (), True
    best = _cheapest(u0, A, b)
    if best is not None:
        return best[0], best[1], True
    relaxation, corner = _minimax(A, b)
    relaxed = b - max(relaxation, 0.0) * (1.0 + 1e-9) * np.linalg.norm(A, axis=1)
    best = _cheapest(u0, A, relaxed)
    if best is None:  # only rounding can get here: the minimax point itself
        return corner, (), False
    return best[0], best[1], False


def _feasible(A: FloatArray, b: FloatArray, points: FloatArray, per_constraint: bool = False
              ) -> NDArray[np.bool_]:
    """Which of ``points`` (c, 2) meet every constraint, to rounding ((c, m) with
    ``per_constraint``: which constraints each meets)."""
    slack = points @ A.T - b
    scale = 1.0 + np.abs(b) + np.linalg.norm(points, axis=1)[:, None] * np.linalg.norm(A, axis=1)
    ok = slack >= -_FEASIBILITY_RTOL * scale
    return ok if per_constraint else np.all(ok, axis=1)


def _cheapest(u0: FloatArray, A: FloatArray, b: FloatArray
              ) -> tuple[FloatArray, tuple[int, ...]] | None:
    """The cheapest feasible point among the projections of ``u0`` onto each constraint line and
    the corners of every two lines (None when none is feasible). The optimum is one of them: at
    most two independent constraints bind at a vertex of the plane."""
    norms2 = np.einsum("ij,ij->i", A, A)
    singles = u0 + ((b - A @ u0) / norms2)[:, None] * A
    k, m = np.triu_indices(len(b), 1)
    det = A[k, 0] * A[m, 1] - A[k, 1] * A[m, 0]
    independent = np.abs(det) > 1e-12 * np.sqrt(norms2[k] * norms2[m])
    k, m, det = k[independent], m[independent], det[independent]
    corners = np.column_stack([(b[k] * A[m, 1] - A[k, 1] * b[m]) / det,
                               (A[k, 0] * b[m] - b[k] * A[m, 0]) / det])  # Cramer's rule
    points = np.vstack([singles, corners])
    feasible = _feasible(A, b, points)
    if not feasible.any():
        return None
    cost = np.where(feasible, np.einsum("ij,ij->i", points - u0, points - u0), np.inf)
    best = int(np.argmin(cost))
    if best < len(b):
        return singles[best], (best,)
    c = best - len(b)
    return corners[c], (int(k[c]), int(m[c]))


def _minimax(A: FloatArray, b: FloatArray) -> tuple[float, FloatArray]:
    """min over u of max_k (b_k - A_k u) / |A_k|: the least common relaxation and where."""
    norms = np.linalg.norm(A, axis=1)
    n, beta = A / norms[:, None], b / norms
    best_s, best_u = np.inf, np.zeros(2)
    candidates: list[FloatArray] = []
    for k, m, j in combinations(range(len(b)), 3):  # three equal violations: a vertex
        M = np.column_stack([n[[k, m, j]], np.ones(3)])
        if abs(np.linalg.det(M)) > 1e-12:
            candidates.append(np.linalg.solve(M, beta[[k, m, j]])[:2])
    for k, m in combinations(range(len(b)), 2):  # two opposite normals: any point between
        if n[k] @ n[m] < -1.0 + 1e-12:
            candidates.append(0.5 * (beta[k] * n[k] + beta[m] * n[m]))
    for u in candidates:
        s = float(np.max(beta - n @ u))
        if s < best_s:
            best_s, best_u = s, u
    return best_s, best_u


def safety_filter(
    pose: ArrayLike,
    v_nom: float,
    omega_nom: float,
    neighbours: Sequence[Neighbour],
    frame: ArrayLike,
    params: SafetyParams,
) -> FilterResult:
    """Filter robot i's nominal command (v_nom [m/s], omega_nom [rad/s]) at ``pose``.

    ``neighbours``: what i senses of the others; ``frame``: the common velocity w (world, [m/s],
    :func:`frame_velocity` of the frame robot; zeros for the plain split). The result carries
    the nominal (v, omega) themselves when no constraint binds.
    """
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,):
        raise SafetyError(f"pose must be (x, y, theta), got shape {p.shape}")
    ahead = params.lookahead_m
    others = np.reshape(np.array([n.pose for n in neighbours], dtype=float), (-1, 3))
    nearest = float(np.min(np.hypot(others[:, 0] - p[0], others[:, 1] - p[1]), initial=np.inf))
    A, b, _, cooperative = constraints(p, neighbours, frame, params)
    u_nom = lookahead_velocity(p[2], v_nom, omega_nom, ahead)
    violated = ~_feasible(A, b, u_nom[None, :], per_constraint=True)[0]
    if not violated.any():
        return FilterResult(float(v_nom), float(omega_nom), 0, 0, 0.0, nearest, True, len(b))
    target = u_nom
    speed = float(np.hypot(*u_nom))
    if params.keep_right > 0.0 and speed > 0.0 and cooperative.any():
        # turn right of the nominal direction by keep_right x the approach speed removed by the
        # filtered neighbours (one that does not filter moves on by itself: no deadlock)
        removed = float(np.sum(np.maximum((b - A @ u_nom) / np.linalg.norm(A, axis=1), 0.0),
                               where=cooperative))
        turn = params.keep_right * min(removed, speed)  # at most keep_right x the nominal speed
        target = u_nom + turn / speed * np.array([u_nom[1], -u_nom[0]])
    u, active, feasible = project(target, A, b)
    v_out, w_out = body_velocity(p[2], u, ahead)
    return FilterResult(float(v_out), float(w_out), int(violated.sum()), len(active),
                        float(np.hypot(*(u - u_nom))), nearest, feasible, len(b))


def expected_twist(
    v_cmd: float, omega_cmd: float, slip_estimate: ArrayLike, geometry: WheelGeometry
) -> tuple[float, float]:
    """The motion a controller expects from its slip-compensated command: the inverse of
    :func:`formation_core.kinematics.compensated_twist` (its wheel speeds under slip mu_hat)."""
    v, w = wheels_to_body(body_to_wheels(v_cmd, omega_cmd, geometry), geometry, slip_estimate)
    return float(v), float(w)


def command_twist(
    v: float, omega: float, slip_estimate: ArrayLike, geometry: WheelGeometry
) -> tuple[float, float]:
    """The slip-compensated command that gives the motion (v, omega) under slip mu_hat."""
    v_cmd, w_cmd = compensated_twist(v, omega, slip_estimate, geometry)
    return float(v_cmd), float(w_cmd)


RESPONSE_FORGETTING = 0.9  # per sample: the measured response averages over ~10 control periods
RESPONSE_EXCITATION = 10.0  # [(rad/s)^2] least weighted sum of squared wheel commands to trust it


@dataclass(frozen=True)
class WheelResponse:
    """What each wheel actually rolls per commanded wheel speed (1/mu under slip mu), measured.

    The filter's guarantee is about the robot's actual motion, so it should not rest on the
    controller's slip estimate having converged (an adaptive law starts far off, and reads a
    filtered command's effect as slip). Each control period compares the wheel speeds commanded
    over the last period, ``c = body_to_wheels(command)``, with those the odometry's twist shows
    the wheels rolled, ``a = body_to_wheels(v, omega)``: per wheel the least-squares ratio
    ``sum c a / sum c^2`` with forgetting :data:`RESPONSE_FORGETTING`, trusted once
    ``sum c^2 >= RESPONSE_EXCITATION`` and within [0.1, 10] (else the caller's fallback, the
    controller's mu_hat).
    """

    cc: tuple[float, float] = (0.0, 0.0)
    ca: tuple[float, float] = (0.0, 0.0)

    def updated(self, commanded: ArrayLike, rolled: ArrayLike) -> WheelResponse:
        c, a = np.asarray(commanded, dtype=float), np.asarray(rolled, dtype=float)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(a))):
            return self
        cc = RESPONSE_FORGETTING * np.asarray(self.cc) + c * c
        ca = RESPONSE_FORGETTING * np.asarray(self.ca) + c * a
        return WheelResponse((float(cc[0]), float(cc[1])), (float(ca[0]), float(ca[1])))

    def slip(self, fallback: ArrayLike) -> FloatArray:
        """The effective slip ratio per wheel (1 / response) where measured and positive, else
        ``fallback``."""
        cc, ca = np.asarray(self.cc), np.asarray(self.ca)
        out = np.asarray(fallback, dtype=float).copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            measured = cc / ca
        good = (cc >= RESPONSE_EXCITATION) & (measured >= 0.1) & (measured <= 10.0)
        out[good] = measured[good]
        return out


def wheel_speeds(v: float, omega: float, geometry: WheelGeometry) -> FloatArray:
    """The no-slip wheel speeds (u_1, u_2) [rad/s] of a body twist."""
    return np.asarray(body_to_wheels(v, omega, geometry), dtype=float)


def step_deviation_bound(u: ArrayLike, omega: ArrayLike, dt: float) -> FloatArray:
    """Upper bound [m] on how far a look-ahead point moving at ``u`` (..., 2) with the body turning
    at ``omega`` (...) ends from the straight step ``q + u dt`` after ``dt``: the exact
    displacement is ``dt s(phi) R(phi/2) u`` (phi = omega dt, s = sin(phi/2)/(phi/2)), and
    ``|s R(x) - I| <= |x|`` for x = phi/2."""
    return dt * np.linalg.norm(np.asarray(u, dtype=float), axis=-1) * 0.5 * np.abs(
        np.asarray(omega, dtype=float) * dt)


def separation_tolerance(deviation_m: float, dt: float, params: SafetyParams) -> float:
    """How far below d the sampled centre distance can get when each step's pair displacement
    ``Delta_{k+1} - Delta_k`` is off the straight one by at most ``deviation_m`` (the sum of both
    robots' :func:`step_deviation_bound`): ``deviation_m / (gamma dt)``.

    Proof: the straight step gives ``|Delta'|^2 >= D^2 + c (r_k^2 - D^2)``, c = 1 - gamma dt in
    [0, 1), r = |Delta|; ``sqrt((1 - c) D^2 + c r^2)`` is convex in r with slope c at r = D, so
    ``r_{k+1} >= |Delta'| - eps >= D + c (r_k - D) - eps``, and from r_0 >= D by induction
    ``r_k >= D - eps / (1 - c)``. The centres are at most 2 l closer than the look-ahead points.
    """
    return float(deviation_m) / (params.gamma * dt)
