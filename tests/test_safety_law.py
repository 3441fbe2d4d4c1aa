"""The safety filter (formation_core/safety.py) against what its proof promises: the QP is solved
exactly, the nominal command passes untouched when nothing binds, and along simulated crossings
of unicycles the distance never drops below d by more than the discretisation bound."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from formation_core.angles import wrap_angle
from formation_core.kinematics import WheelGeometry, unicycle_step
from formation_core.safety import (
    Neighbour,
    SafetyError,
    SafetyParams,
    body_velocity,
    command_twist,
    constraints,
    expected_twist,
    frame_velocity,
    lookahead_point,
    lookahead_velocity,
    project,
    safety_filter,
    separation_tolerance,
    step_deviation_bound,
)
from swarm_ros.params import check_safety_overrides

DT = 0.02  # the swarm's control period (50 Hz)


def go_to(pose: np.ndarray, goal: np.ndarray, goal_velocity: np.ndarray) -> tuple[float, float]:
    """A nominal unicycle law that heads straight for a (moving) goal, up to 1.2 m/s."""
    aim = goal - pose[:2] + 0.3 * goal_velocity
    distance = float(np.hypot(*aim))
    bearing = float(wrap_angle(math.atan2(aim[1], aim[0]) - pose[2]))
    speed = min(1.2, 1.5 * distance + float(np.hypot(*goal_velocity)))
    return speed * math.cos(bearing), 4.0 * bearing


@dataclass
class Run:
    centre_min_m: float  # least centre distance over every pair and step
    lookahead_min_m: float  # least look-ahead point distance (the barrier's own quantity)
    worst_step_m: float  # most negative r_{k+1} - [D + c (r_k - D) - eps_k] (>= 0 by the proof)
    deviation_m: float  # largest eps_k (both robots' step deviation bounds)
    worst_bound_m: float  # most negative r_k - (D - G_k), G_k = c G_{k-1} + eps_k (>= 0 by the proof)
    bound_at_closest_m: float  # G_k where r_k is least: how far below D the proof allowed r there
    final_error_m: float  # farthest robot from its goal at the end
    infeasible: int
    active_steps: int


def simulate(starts: np.ndarray, goals: np.ndarray, params: SafetyParams | None,
             seconds: float, drift: np.ndarray | None = None,
             uncooperative: frozenset[int] = frozenset()) -> Run:
    """Robots at ``starts`` (n, 3) drive to ``goals`` (n, 2), which translate at ``drift`` (a
    moving formation: the common frame velocity); every step each filtered robot filters its
    nominal command on the others' current poses; unicycle_step holds commands over DT.
    ``params=None``: no filter. Robots in ``uncooperative`` run no filter and the others avoid
    them alone."""
    n = len(starts)
    poses = np.array(starts, dtype=float)
    goals = np.array(goals, dtype=float)
    drift = np.zeros(2) if drift is None else np.asarray(drift, dtype=float)
    check = params or SafetyParams()
    ahead, big_d = check.lookahead_m, check.lookahead_separation_m
    c = 1.0 - check.gamma * DT
    twists = np.zeros((n, 2))
    out = Run(np.inf, np.inf, np.inf, 0.0, np.inf, 0.0, 0.0, 0, 0)
    bound = np.zeros((n, n))
    for _ in range(int(round(seconds / DT))):
        commands = []
        for i in range(n):
            v_nom, w_nom = go_to(poses[i], goals[i], drift)
            if params is None or i in uncooperative:
                commands.append((v_nom, w_nom))
                continue
            others = [Neighbour(tuple(poses[j]), float(twists[j, 0]), float(twists[j, 1]),
                                j not in uncooperative)
                      for j in range(n) if j != i]
            r = safety_filter(poses[i], v_nom, w_nom, others, drift, params)
            out.infeasible += not r.feasible
            out.active_steps += r.violated > 0
            commands.append((r.v, r.omega))
        new = np.array([unicycle_step(poses[i], *commands[i], DT) for i in range(n)])
        u = [lookahead_velocity(poses[i][2], *commands[i], ahead) for i in range(n)]
        eps = [float(step_deviation_bound(u[i], commands[i][1], DT)) for i in range(n)]
        for i in range(n):
            for j in range(i + 1, n):
                r0 = float(np.hypot(*(lookahead_point(poses[i], ahead) - lookahead_point(poses[j], ahead))))
                r1 = float(np.hypot(*(lookahead_point(new[i], ahead) - lookahead_point(new[j], ahead))))
                out.centre_min_m = min(out.centre_min_m, float(np.hypot(*(new[i, :2] - new[j, :2]))))
                bound[i, j] = c * bound[i, j] + eps[i] + eps[j]
                if r1 < out.lookahead_min_m:
                    out.lookahead_min_m, out.bound_at_closest_m = r1, bound[i, j]
                sensed = np.hypot(*(poses[i, :2] - poses[j, :2])) <= check.sensing_radius_m
                if params is not None and sensed:
                    out.worst_step_m = min(out.worst_step_m, r1 - (big_d + c * (r0 - big_d)
                                                                   - eps[i] - eps[j]))
                    out.deviation_m = max(out.deviation_m, eps[i] + eps[j])
                    out.worst_bound_m = min(out.worst_bound_m, r1 - (big_d - bound[i, j]))
        twists = np.array(commands)
        poses = new
        goals = goals + drift * DT
    out.final_error_m = float(np.max(np.hypot(*(poses[:, :2] - goals).T)))
    return out


def crossing(rng: np.random.Generator, n: int, radius: float = 1.4
             ) -> tuple[np.ndarray, np.ndarray]:
    """n robots spread on a circle, each going to the far side (every path crosses the centre),
    headings and goals jittered; starts at least 0.2 m farther apart than any test's D."""
    angles = np.arange(n) * 2.0 * np.pi / n + rng.uniform(-0.15, 0.15, n)
    starts = np.column_stack([radius * np.cos(angles), radius * np.sin(angles),
                              angles + np.pi + rng.normal(0.0, 0.3, n)])
    goals = -starts[:, :2] + rng.normal(0.0, 0.1, (n, 2))
    return starts, goals


# -- the map between (v, omega) and the look-ahead velocity ---------------------------------------


def test_lookahead_velocity_and_back_are_inverse() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        theta, v, w = rng.uniform(-np.pi, np.pi), rng.normal(), rng.normal() * 3
        ahead = rng.uniform(0.01, 0.5)
        u = lookahead_velocity(theta, v, w, ahead)
        np.testing.assert_allclose(body_velocity(theta, u, ahead), (v, w), rtol=1e-12, atol=1e-12)
        # and u is the derivative of the look-ahead point along the exact unicycle motion
        pose = np.array([rng.normal(), rng.normal(), theta])
        tiny = 1e-6
        numeric = (lookahead_point(unicycle_step(pose, v, w, tiny), ahead)
                   - lookahead_point(unicycle_step(pose, v, w, -tiny), ahead)) / (2 * tiny)
        np.testing.assert_allclose(numeric, u, atol=1e-6)


def test_slip_decompensation_inverts_the_controllers_compensation() -> None:
    geometry = WheelGeometry(0.05, 0.10)
    for mu in [(1.0, 1.0), (1.5, 1.5), (1.2, 1.9)]:
        v, w = expected_twist(*command_twist(0.7, -1.3, mu, geometry), mu, geometry)
        assert (v, w) == pytest.approx((0.7, -1.3), abs=1e-12)


def test_step_deviation_bound_holds_for_exact_arcs() -> None:
    """|q(dt) - q - u dt| <= dt |u| |omega dt| / 2 along the exact unicycle arc."""
    rng = np.random.default_rng(2)
    for _ in range(500):
        pose = np.array([*rng.normal(size=2), rng.uniform(-np.pi, np.pi)])
        v, w, ahead = rng.normal() * 2, rng.normal() * 20, rng.uniform(0.01, 0.3)
        u = lookahead_velocity(pose[2], v, w, ahead)
        off = lookahead_point(unicycle_step(pose, v, w, DT), ahead) - lookahead_point(pose, ahead) - u * DT
        assert np.hypot(*off) <= step_deviation_bound(u, w, DT) * (1 + 1e-9) + 1e-15


# -- the QP ------------------------------------------------------------------------------------


def test_nominal_command_is_returned_bit_for_bit_when_nothing_binds() -> None:
    rng = np.random.default_rng(3)
    params = SafetyParams(keep_right=1.0)
    checked = 0
    for _ in range(300):
        pose = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        others = [Neighbour((*rng.uniform(-2.5, 2.5, 2), rng.uniform(-np.pi, np.pi)))
                  for _ in range(4)]
        v_nom, w_nom = rng.normal(), rng.normal()
        A, b, _, _ = constraints(pose, others, (0.0, 0.0), params)
        u_nom = lookahead_velocity(pose[2], v_nom, w_nom, params.lookahead_m)
        if len(b) and not np.all(A @ u_nom >= b):
            continue
        r = safety_filter(pose, v_nom, w_nom, others, (0.0, 0.0), params)
        assert (r.v, r.omega, r.violated, r.active, r.correction_m_s) == (v_nom, w_nom, 0, 0, 0.0)
        checked += 1
    assert checked > 100
    # no neighbour in range at all
    r = safety_filter((0.0, 0.0, 0.3), 0.4, -0.2, [Neighbour((9.0, 9.0, 0.0))], (0, 0), params)
    assert (r.v, r.omega, r.constraints, r.min_distance_m) == (0.4, -0.2, 0, pytest.approx(9 * 2 ** 0.5))


def kkt_residual(u: np.ndarray, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray) -> float:
    """How far u is from the KKT point of min |u - u_nom|^2 s.t. A u >= b (0: optimal; for a
    strictly convex QP the KKT conditions are sufficient)."""
    slack = A @ u - b
    tight = np.abs(slack) <= 1e-9 * (1 + np.abs(b))
    assert np.all(slack >= -1e-9 * (1 + np.abs(b))), "infeasible"
    if not tight.any():
        return float(np.hypot(*(u - u_nom)))
    lam, *_ = np.linalg.lstsq(A[tight].T, u - u_nom, rcond=None)
    stationarity = float(np.hypot(*(A[tight].T @ lam - (u - u_nom))))
    return stationarity + float(max(0.0, -lam.min()))


def test_projection_is_the_exact_qp_optimum() -> None:
    rng = np.random.default_rng(4)
    for trial in range(400):
        m = rng.integers(1, 7)
        A = rng.normal(size=(m, 2))
        anchor = rng.normal(size=2)  # a feasible point, so that the programme has a solution
        b = A @ anchor - rng.exponential(0.5, m)
        u_nom = rng.normal(size=2) * 2
        u, active, feasible = project(u_nom, A, b)
        assert feasible
        assert kkt_residual(u, u_nom, A, b) < 1e-9, trial
        # no random feasible point is cheaper
        samples = anchor + rng.normal(size=(2000, 2)) * 2
        ok = np.all(samples @ A.T >= b, axis=1)
        if ok.any():
            assert np.min(np.sum((samples[ok] - u_nom) ** 2, axis=1)) >= np.sum((u - u_nom) ** 2) - 1e-12
        assert len(active) <= 2


def test_one_constraint_is_the_closed_form_projection() -> None:
    a, b, u_nom = np.array([2.0, -1.0]), 1.5, np.array([-0.3, 0.4])
    u, active, _ = project(u_nom, a[None, :], [b])
    expected = u_nom + (b - a @ u_nom) / (a @ a) * a
    np.testing.assert_allclose(u, expected, rtol=1e-14)
    assert active == (0,)


def test_infeasible_constraints_are_relaxed_by_the_least_common_amount() -> None:
    """Squeezed from both sides and from ahead (only possible with h < 0): the answer minimises
    the largest normalised violation, and says it was infeasible."""
    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.3, -1.0]])
    b = np.array([1.0, 1.0, 0.5, 0.8])
    u, _, feasible = project([0.2, 0.1], A, b)
    assert not feasible and np.all(np.isfinite(u))
    worst = np.max((b - A @ u) / np.linalg.norm(A, axis=1))
    grid = np.stack(np.meshgrid(np.linspace(-3, 3, 601), np.linspace(-3, 3, 601)), -1).reshape(-1, 2)
    best = np.min(np.max((b - grid @ A.T) / np.linalg.norm(A, axis=1), axis=1))
    assert worst <= best + 1e-9


def test_translating_formation_is_not_slowed_in_the_leaders_frame() -> None:
    """Two robots one behind the other at 0.8 m, both at 1 m/s: the split in the common frame
    leaves them alone, the plain split (w = 0) brakes the one behind."""
    params = SafetyParams(min_separation_m=0.3, lookahead_m=0.1, gamma=5.0)
    behind, ahead = (0.0, 0.0, 0.0), Neighbour((0.8, 0.0, 0.0), 1.0, 0.0)
    moving = safety_filter(behind, 1.0, 0.0, [ahead], frame_velocity(ahead.pose, 1.0), params)
    still = safety_filter(behind, 1.0, 0.0, [ahead], (0.0, 0.0), params)
    assert (moving.v, moving.violated) == (1.0, 0)
    assert still.violated == 1 and still.v < 0.9


# -- along trajectories ----------------------------------------------------------------------


PARAMS = [SafetyParams(0.3, 0.1, 10.0, 2.0, 1.0), SafetyParams(0.25, 0.05, 5.0, 2.0, 1.0),
          SafetyParams(0.4, 0.15, 20.0, 2.5, 2.0)]


@pytest.mark.parametrize("k", range(len(PARAMS)))
def test_random_crossings_keep_the_separation(k: int) -> None:
    """Crossings of 3-5 robots (every path through the centre): with the filter the distance never
    drops below d minus the step bound; without it, it does (so the scenarios are dangerous)."""
    params = PARAMS[k]
    rng = np.random.default_rng(10 + k)
    for trial in range(3):
        starts, goals = crossing(rng, int(rng.integers(3, 6)))
        drift = rng.normal(0.0, 0.2, 2) if trial == 2 else None
        free = simulate(starts, goals, None, 6.0, drift)
        safe = simulate(starts, goals, params, 6.0, drift)
        tolerance = separation_tolerance(safe.deviation_m, DT, params)
        print(f"params {k} trial {trial} ({len(starts)} robots): without filter "
              f"{free.centre_min_m:.3f} m, with {safe.centre_min_m:.3f} m (look-ahead "
              f"{safe.lookahead_min_m:.4f} m, D {params.lookahead_separation_m:.2f} m, allowed "
              f"{safe.bound_at_closest_m * 1000:.2f} mm below there, {tolerance * 1000:.1f} mm "
              f"anywhere), final error {safe.final_error_m:.3f} m (without {free.final_error_m:.3f} m)")
        assert free.centre_min_m < params.min_separation_m - 0.05
        assert safe.infeasible == 0 and safe.active_steps > 0
        # the induction step of the proof, every sensed pair, every step; and what it gives
        assert safe.worst_step_m >= -1e-12
        assert safe.worst_bound_m >= -1e-12
        assert safe.lookahead_min_m >= params.lookahead_separation_m - tolerance - 1e-12
        assert safe.centre_min_m >= params.min_separation_m - tolerance - 1e-12
        assert tolerance < 0.15 * params.min_separation_m  # the bound is small at the control rate
        # and keep_right resolved every meeting: the robots get where they would without it
        assert safe.final_error_m < free.final_error_m + 0.05


def test_head_on_meeting_stalls_without_keep_right_and_passes_with_it() -> None:
    starts = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, np.pi]])
    goals = np.array([[1.0, 0.0], [-1.0, 0.0]])
    plain = simulate(starts, goals, SafetyParams(0.3, 0.1, 10.0, 2.0, 0.0), 6.0)
    right = simulate(starts, goals, SafetyParams(0.3, 0.1, 10.0, 2.0, 1.0), 6.0)
    assert plain.centre_min_m >= 0.3 - 1e-9 and right.centre_min_m >= 0.3 - 1e-9
    assert plain.final_error_m > 1.0  # nose to nose, for ever
    assert right.final_error_m < 0.05


def test_robot_without_a_filter_is_avoided_by_the_other_alone() -> None:
    starts = np.array([[-1.2, 0.05, 0.0], [1.2, 0.0, np.pi]])
    goals = np.array([[1.2, 0.0], [-1.2, 0.0]])
    params = SafetyParams(0.3, 0.1, 10.0, 2.0, 1.0)
    run = simulate(starts, goals, params, 6.0, uncooperative=frozenset({1}))
    # the other's velocity is assumed held over a step: the bound adds its change, tiny here
    assert run.centre_min_m >= 0.3 - separation_tolerance(run.deviation_m, DT, params) - 0.005
    assert run.final_error_m < 0.05


# -- parameters ------------------------------------------------------------------------------


@pytest.mark.parametrize("bad, message", [
    ({"min_separation_m": 0.0}, "min_separation_m must be a finite number > 0, got 0.0"),
    ({"gamma": float("nan")}, "gamma must be a finite number > 0, got nan"),
    ({"keep_right": -1.0}, "keep_right must be a finite number >= 0, got -1.0"),
    ({"sensing_radius_m": 0.4},
     "sensing_radius_m must exceed min_separation_m + 2 lookahead_m = 0.4, got 0.4"),
    ({"gamma": 60.0}, "gamma must be <= the control rate 50 Hz (gamma dt <= 1), got 60.0"),
    ({"robots": "a,b"}, "robots: set by the topology (the topology's filtered robots)"),
])
def test_bad_parameters_are_one_clear_error(bad: dict, message: str) -> None:
    with pytest.raises(SafetyError) as err:
        check_safety_overrides(bad.items(), 50.0)
    assert str(err.value) == message


def test_wheel_response_measures_the_true_slip_and_falls_back_without_excitation() -> None:
    from formation_core.kinematics import wheels_to_body
    from formation_core.safety import WheelResponse, wheel_speeds

    geometry = WheelGeometry(0.05, 0.10)
    mu = np.array([1.5, 1.9])
    rng = np.random.default_rng(5)
    response = WheelResponse()
    assert np.array_equal(response.slip([1.2, 1.3]), [1.2, 1.3])  # nothing measured yet
    for _ in range(5):
        command = wheel_speeds(rng.uniform(0.2, 1.0), rng.uniform(-2, 2), geometry)
        v, w = wheels_to_body(command, geometry, mu)  # what the odometry's twist shows
        response = response.updated(command, wheel_speeds(v, w, geometry))
    np.testing.assert_allclose(response.slip([1.0, 1.0]), mu, rtol=1e-12)
    # a robot standing still teaches nothing: the fallback (the controller's mu_hat) is used
    still = WheelResponse().updated([0.01, -0.01], [0.0, 0.0])
    assert np.array_equal(still.slip([1.4, 1.6]), [1.4, 1.6])
