"""Slip identification from motion (formation_core.adaptation, beyond the paper): what its
argument promises (docs/laws.md), clean and under pose noise, and the law defects of issue 24
item 3 (a late pose's interval, a fast turn, a slot near standstill)."""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from formation_core.adaptation import (
    IdentifierGains,
    SlipEvidence,
    confidence,
    first_evidence,
    gather_evidence,
    identified,
    interrupted,
    noise_variance,
    slip_uncertainty,
    wheel_travel,
)
from formation_core.follower import OffsetFrame, target_of
from formation_core.kinematics import WheelGeometry, plant_wheels, unicycle_step
from formation_core.leader import LeaderMode
from formation_core.steps import LatePoses, leader_step, learn
from swarm_ros import params

GEOMETRY = WheelGeometry(0.05, 0.10, 200.0)
GAINS = IdentifierGains(0.5)
BOUNDS = (0.5, 5.0)
H = 0.02


def _ground(wheels: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v, omega) of wheels commanded at ``wheels`` [rad/s] slipping by ``mu``."""
    rolled = GEOMETRY.radius_m * wheels / mu
    return 0.5 * (rolled[..., 0] + rolled[..., 1]), (rolled[..., 1] - rolled[..., 0]) / (
        2.0 * GEOMETRY.half_track_m)


def test_constant_slip_is_read_exactly_from_clean_poses() -> None:
    """On an arc with clean poses the filter's 1/mu is within 0.1 % of the truth after ten
    periods and exact after three seconds (its noise estimate falls from its prior to the floor),
    and the step towards it is a contraction: mu - mu_hat -> (1 - gamma w)(mu - mu_hat)."""
    mu = np.array([1.5, 1.9])
    wheels = np.array([8.0, 9.5])
    v, omega = _ground(wheels, mu)
    pose = np.array([0.0, 0.0, 0.4])
    e = first_evidence(pose, wheels, np.array([1.0, 1.0]), GAINS, GEOMETRY.half_track_m)
    errors = []
    for _ in range(150):
        pose = unicycle_step(pose, v, omega, H)
        e = gather_evidence(e, pose, H, GEOMETRY.radius_m, GEOMETRY.half_track_m, GAINS, BOUNDS)
        errors.append(np.max(np.abs(1.0 / e.inverse / mu - 1.0)))
    assert errors[10] < 1e-3 and errors[-1] < 1e-8, errors[::10]
    w = confidence(e, GAINS)
    assert np.all(w == 1.0)  # the filter is sure: full gain
    hat = np.array([1.1, 2.6])
    new = identified(hat, e, GAINS, BOUNDS)
    np.testing.assert_allclose(mu - new, (1.0 - GAINS.gain) * (mu - hat), atol=1e-7)


def test_nothing_is_learnt_without_motion_or_over_an_interrupted_period() -> None:
    pose = np.array([0.3, -0.2, 1.0])
    e = first_evidence(pose, np.zeros(2), np.array([1.5, 1.5]), GAINS, GEOMETRY.half_track_m)
    for _ in range(50):
        e = gather_evidence(e, pose, H, GEOMETRY.radius_m, GEOMETRY.half_track_m, GAINS, BOUNDS)
    assert np.all(confidence(e, GAINS) == 0.0)
    np.testing.assert_array_equal(identified(np.array([1.5, 1.5]), e, GAINS, BOUNDS), [1.5, 1.5])
    # an interrupted period (the robot was stopped by someone else) teaches nothing, whatever moved
    e = interrupted(e._replace(wheels=np.array([9.0, 9.0])))
    assert e is not None
    moved = gather_evidence(e, pose + [0.5, 0.0, 0.0], H, GEOMETRY.radius_m, GEOMETRY.half_track_m,
                            GAINS, BOUNDS)
    np.testing.assert_array_equal(moved.inverse, e.inverse)
    np.testing.assert_array_equal(moved.pose, pose + [0.5, 0.0, 0.0])  # anchored anew


# open-loop wheel commands (left, right) [rad/s] of each case, over time t [s]
CASES: dict[str, Callable[[float], tuple[float, float]]] = {
    "slow": lambda t: (1.0, 1.0),  # 5 cm/s before slip
    "reversing": lambda t: (2.0 * np.sin(0.5 * t), 2.0 * np.sin(0.5 * t)),
    "arc": lambda t: (5.0, 7.0),
    "pure rotation": lambda t: (-3.0, 3.0),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_v2_slip_term_does_not_increase_in_expectation_under_pose_noise(case: str) -> None:
    """Random slips, random starting estimates, 3 mm / 5 mrad of pose noise, 400 runs at once
    (the batch path of the same functions): the mean of V2's slip term,
    sum_k (mu_k - mu_hat_k)^2 / (2 mu_k) (beta = 1, the gradient law off), never grows by more
    than the filter's own noise ball, and ends far below where it started."""
    rng = np.random.default_rng(11)
    runs = 400
    mu = rng.uniform(1.2, 2.5, (runs, 2))
    hat = rng.uniform(0.8, 3.0, (runs, 2))
    pose = np.column_stack([rng.uniform(-1, 1, runs), rng.uniform(-1, 1, runs),
                            rng.uniform(-np.pi, np.pi, runs)])
    noise = np.array([0.003, 0.003, 0.005])
    adapt = np.ones(runs, dtype=bool)
    e: SlipEvidence | None = None
    v2 = []
    ball = []
    for k in range(int(20.0 / H)):
        wheels = np.tile(CASES[case](k * H), (runs, 1))
        measured = pose + rng.normal(0.0, 1.0, pose.shape) * noise
        hat, e = learn(hat, np.zeros((runs, 2)), H if e is not None else 0.0, BOUNDS, adapt, True,
                       GAINS, e, measured, GEOMETRY)
        e = (first_evidence(measured, wheels, hat, GAINS, GEOMETRY.half_track_m) if e is None
             else e._replace(pose=measured, wheels=wheels))
        if k % 50 == 0:
            v2.append(float(np.mean(np.sum((mu - hat) ** 2 / (2.0 * mu), axis=1))))
            ball.append(float(np.mean(np.sum(slip_uncertainty(e) ** 2 / (2.0 * mu), axis=1))))
        v, omega = _ground(wheels, mu)
        pose = unicycle_step(pose, v, omega, H)
    assert v2[-1] < 0.01 * v2[0], v2
    for j in range(1, len(v2)):
        assert v2[j] <= v2[j - 1] + ball[j - 1], (j, v2, ball)


def _standing_leader(noise: tuple[float, float], seconds: float, mu0: float = 1.5,
                     slip: tuple[float, float] = (1.5, 1.5)) -> tuple[np.ndarray, SlipEvidence]:
    """A leader held at a reference at rest for ``seconds``, closed loop, noisy poses: every
    slip estimate it had (n, 2), and its identifier's evidence at the end."""
    p = params.node_defaults(params.LEADER_CONTROLLER)
    gains, ident = params.leader_gains(p), params.identifier_gains(p)
    rng = np.random.default_rng(4)
    pose = np.array([0.2, -0.1, 0.3])
    ref = pose.copy()
    mu, e, v, w = np.full(2, mu0), None, 0.0, 0.0
    out = []
    for k in range(int(seconds / H)):
        seen = pose + rng.normal(0.0, 1.0, 3) * (noise[0], noise[0], noise[1])
        step = leader_step(mu, seen, v, w, ref, 0.0, 0.0, 0.0, gains=gains,
                           mode=LeaderMode.ADAPTIVE, geometry=GEOMETRY,
                           horizon_s=0.5 * H if k else 0.0, dt_s=H if k else 0.0, adapt=True,
                           identify=ident, evidence=e)
        mu, e = step.next_slip_estimate, step.evidence
        out.append(mu)
        v, w = _ground(plant_wheels(step.v_command, step.omega_command, GEOMETRY), np.array(slip))
        pose = unicycle_step(pose, v, w, H)
    assert e is not None
    return np.array(out), e


def test_a_standing_robot_keeps_its_estimate_under_pose_noise_and_learns_the_noise() -> None:
    """Issue 24: at rest, 3 mm / 5 mrad, the old identifier drove every estimate to its lower
    bound (0.5) within seconds. Now every estimate stays within 1 % of where it started over
    60 s, and the noise, declared nowhere, is estimated within 10 %."""
    estimates, e = _standing_leader((0.003, 0.005), 60.0)
    assert np.max(np.abs(estimates / 1.5 - 1.0)) < 0.01
    sigma = np.sqrt(noise_variance(e, params.identifier_gains(
        params.node_defaults(params.LEADER_CONTROLLER))))
    np.testing.assert_allclose(sigma, [0.003, 0.005], rtol=0.1)


def test_a_declared_noise_is_used_as_declared() -> None:
    declared = IdentifierGains(0.5, pose_noise_m=0.004, heading_noise_rad=0.01)
    e = first_evidence(np.zeros(3), np.zeros(2), np.ones(2), declared, 0.1)
    np.testing.assert_allclose(np.sqrt(noise_variance(e, declared)), [0.004, 0.01])


def test_a_fast_turn_is_not_read_backwards() -> None:
    """70 rad/s at 20 Hz turns 3.5 rad in one period: wrapped into (-pi, pi] it read
    [0.278, -0.278] m; unwrapped around the commanded turn it is [-0.35, 0.35] m."""
    start = np.array([0.0, 0.0, 0.2])
    end = unicycle_step(start, 0.0, 70.0, 0.05)
    np.testing.assert_allclose(wheel_travel(start, end, 0.1, expected_turn=3.3), [-0.35, 0.35],
                               atol=1e-12)
    assert wheel_travel(start, end, 0.1)[0] > 0.0  # with no expectation: the short way round


def test_a_late_jittered_pose_source_is_identified_over_its_measured_intervals() -> None:
    """Poses stamped when measured, 50 +- 20 ms before each answer: the evidence covers the
    measured interval, so the filter must take that interval (it took the answers' interval and
    erred by several per cent)."""
    rng = np.random.default_rng(2)
    mu = np.array([1.4, 1.7])
    wheels = np.array([6.0, 7.0])
    v, omega = _ground(wheels, mu)
    start = np.array([0.0, 0.0, 0.1])
    late = LatePoses(0.0, True, GEOMETRY)
    late.sent(0.0, *(float(x) for x in _twist_of(wheels)))
    e: SlipEvidence | None = None
    hat = np.array([1.0, 1.0])
    for k in range(1, 200):
        now = 1.0 + k * H
        measured_s = now - rng.uniform(0.03, 0.07)
        pose = unicycle_step(start, v, omega, measured_s)
        late.to_now(measured_s, now, pose, float(v), float(omega), hat)
        assert late.measured_pose is not None
        hat, e = learn(hat, np.zeros(2), H if e is not None else 0.0, BOUNDS, True, True, GAINS,
                       late.evidence(e), late.measured_pose, GEOMETRY, late.measured_interval_s)
        e = (first_evidence(late.measured_pose, wheels, hat, GAINS, GEOMETRY.half_track_m)
             if e is None else e._replace(pose=late.measured_pose, wheels=wheels))
        late.sent(now, *(float(x) for x in _twist_of(wheels)))
    assert e is not None
    np.testing.assert_allclose(1.0 / e.inverse, mu, rtol=1e-6)
    np.testing.assert_allclose(hat, mu, rtol=1e-6)


def _twist_of(wheels: np.ndarray) -> tuple[float, float]:
    """The unslipped twist whose wheel speeds are ``wheels`` (what a controller sends)."""
    rolled = GEOMETRY.radius_m * wheels
    return 0.5 * (rolled[0] + rolled[1]), (rolled[1] - rolled[0]) / (2.0 * GEOMETRY.half_track_m)


@pytest.mark.parametrize("v, omega, v_rate, omega_rate", [
    (0.0015, 0.0, -0.5, 0.5), (0.0015, 0.001, -0.3, 1.0), (0.003, 0.0, -1.0, 0.5)])
def test_a_leader_frame_slot_turns_at_a_bounded_rate_near_standstill(
        v: float, omega: float, v_rate: float, omega_rate: float) -> None:
    """A leader stopping while it starts to turn, slot 0.4 m behind: the slot's rate was
    (v x a) / |v|^2, -133 rad/s at 1.5 mm/s; now it is bounded by |a| / (2 V0) + |omega|."""
    turn = target_of(0.0, 0.0, 0.0, v, omega, v_rate, omega_rate, -0.4, 0.0, OffsetFrame.LEADER)[4]
    accel = np.hypot(v_rate, 0.4 * omega_rate) + 0.4 * omega * omega + abs(v * omega)
    assert abs(turn) <= accel / (2 * 0.05) + abs(omega)
    assert abs(turn) < 5.0


def test_identification_is_a_parameter() -> None:
    leader = params.node_defaults(params.LEADER_CONTROLLER)
    assert params.identifier_gains(leader) == IdentifierGains(0.5, 0.002, 0.01, 0.0, 0.0, 10.0)
    assert params.identifier_gains({**leader, "identification_gain": 0.0}) is None
    assert params.identifier_gains(params.node_defaults(params.FOLLOWER)) == \
        params.identifier_gains(leader)
