"""The follower law against what its proof promises (SPEC 4), without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.adaptation import update_slip_estimate
from formation_core.follower import (
    FollowerGains,
    FollowerMode,
    OffsetFrame,
    follower_law,
    formation_target,
)
from formation_core.kinematics import (
    ConstantSlip,
    PlantState,
    WheelGeometry,
    body_to_wheels,
    compensated_twist,
    integrate_plant,
    unicycle_step,
)
from formation_core.leader import tracking_error
from formation_core.observer import from_leader_state
from formation_core.profiles import ProfileKind, VelocityProfile, integrate_reference
from swarm_ros.params import FOLLOWER, follower_gains, node_defaults

GEOMETRY = WheelGeometry(0.05, 0.10, 200.0)
PROFILE = VelocityProfile(ProfileKind.TRIANGLE, v_amp=1.0, w_amp=1.0)


def gains() -> FollowerGains:
    return follower_gains(node_defaults(FOLLOWER))


def exact_estimate_run(mode: FollowerMode, slip: tuple[float, float], dt: float = 1e-3,
                       duration: float = 20.0, frame: OffsetFrame = OffsetFrame.WORLD):
    """A follower fed the leader's exact state; returns V (+ slip term) along the run."""
    g = gains()
    offset = (-0.4, 0.1)
    leader = np.array([0.1, 0.3, 0.0])
    follower = PlantState(np.array([-0.2, 0.5, np.radians(5)]), 0.0)
    mu_hat = np.ones(2)
    mu = np.asarray(slip)
    values = []
    for k in range(int(duration / dt)):
        t = k * dt
        v0, w0, v0_dot, w0_dot = PROFILE.evaluate(t)
        est = from_leader_state(t, leader, v0, w0, v0_dot, w0_dot)
        target = formation_target(est, offset, frame)
        err = tracking_error(follower.pose, target.pose)
        cmd = follower_law(err, target.v, target.omega, g, mode, GEOMETRY.half_track_m)
        tilde = mu - mu_hat
        values.append(cmd.lyapunov + np.sum(tilde * tilde / (2 * np.asarray(g.adaptation_gain) * mu)))
        v_cmd, w_cmd = compensated_twist(cmd.v_desired, cmd.omega_desired, mu_hat, GEOMETRY)
        follower = integrate_plant(follower, body_to_wheels(v_cmd, w_cmd, GEOMETRY),
                                   ConstantSlip(*slip), GEOMETRY, t + dt, dt)
        if mode is FollowerMode.ADAPTIVE:
            mu_hat = update_slip_estimate(mu_hat, cmd.slip_rate, dt, g.slip_bounds)
        leader = integrate_reference(leader, PROFILE, t, t + dt)
    return np.array(values), follower, leader, offset


def test_v_never_increases_with_an_exact_estimate_and_no_slip() -> None:
    values, follower, leader, offset = exact_estimate_run(FollowerMode.FIXED, (1.0, 1.0))
    assert np.diff(values).max() <= 1e-7
    assert values[-1] < 0.05 * values[0]
    assert np.hypot(*(leader[:2] + offset - follower.pose[:2])) < 0.01


def test_v_plus_slip_term_never_increases_under_adaptation() -> None:
    values, follower, leader, offset = exact_estimate_run(FollowerMode.ADAPTIVE, (1.5, 1.3))
    assert np.diff(values).max() <= 1e-7
    assert np.hypot(*(leader[:2] + offset - follower.pose[:2])) < 0.02


def test_fixed_mode_under_slip_does_worse_than_adaptive() -> None:
    _, f_fixed, leader, offset = exact_estimate_run(FollowerMode.FIXED, (1.7, 2.0), dt=2e-3)
    _, f_adapt, _, _ = exact_estimate_run(FollowerMode.ADAPTIVE, (1.7, 2.0), dt=2e-3)
    gap_fixed = np.hypot(*(leader[:2] + offset - f_fixed.pose[:2]))
    gap_adapt = np.hypot(*(leader[:2] + offset - f_adapt.pose[:2]))
    assert gap_adapt < gap_fixed


def test_lyapunov_rate_matches_a_finite_difference() -> None:
    g = gains()
    rng = np.random.default_rng(2)
    dt = 1e-6
    for _ in range(200):
        pose = np.array([*rng.normal(0, 0.5, 2), rng.uniform(-np.pi, np.pi)])
        target = pose + np.array([*rng.normal(0, 0.3, 2), rng.normal(0, 0.5)])
        v_t, w_t = rng.normal(0, 1), rng.normal(0, 1)
        cmd = follower_law(tracking_error(pose, target), v_t, w_t, g, FollowerMode.FIXED, 0.1)
        moved = tracking_error(unicycle_step(pose, cmd.v_desired, cmd.omega_desired, dt),
                               unicycle_step(target, v_t, w_t, dt))
        later = follower_law(moved, v_t, w_t, g, FollowerMode.FIXED, 0.1)
        numeric = (later.lyapunov - cmd.lyapunov) / dt
        assert numeric == pytest.approx(cmd.lyapunov_rate, abs=1e-4 + 1e-4 * abs(numeric))
        assert cmd.lyapunov_rate <= 0.0


def test_leader_frame_target_moves_like_the_unicycle_it_claims() -> None:
    """p_t' = v_t (cos th_t, sin th_t) and th_t' = omega_t, by finite differences."""
    dt = 1e-5
    offset = (-0.5, 0.4)
    for t in (0.7, 1.9, 4.2, 8.0):
        def target_at(time: float):
            v, w, v_dot, w_dot = PROFILE.evaluate(time)
            pose = integrate_reference([0.0, 0.0, 0.2], PROFILE, 0.0, time, 1e-4)
            return formation_target(from_leader_state(time, pose, v, w, v_dot, w_dot), offset,
                                    OffsetFrame.LEADER)
        a, b = target_at(t), target_at(t + dt)
        velocity = (np.asarray(b.pose[:2]) - np.asarray(a.pose[:2])) / dt
        expected = a.v * np.array([np.cos(a.pose[2]), np.sin(a.pose[2])])
        np.testing.assert_allclose(velocity, expected, atol=1e-3)
        turn = np.angle(np.exp(1j * (b.pose[2] - a.pose[2]))) / dt
        assert turn == pytest.approx(a.omega, abs=1e-2)
        # the offset turns with the leader
        assert np.hypot(*a.offset_world) == pytest.approx(np.hypot(*offset))


def test_world_frame_target_is_the_estimate_plus_the_offset() -> None:
    est = from_leader_state(0.0, [1.0, 2.0, 0.7], 0.5, 0.2)
    target = formation_target(est, (-0.4, 0.1))
    assert target.pose == pytest.approx((0.6, 2.1, 0.7))
    assert (target.v, target.omega) == (0.5, 0.2)


def test_the_heading_gain_is_critical_within_its_bounds() -> None:
    """k3(v_t) = 2 |v_t| / sqrt(k2) within [k3_min, k3]; k3_min >= k3 gives the paper's constant."""
    from formation_core.follower import heading_gain

    g = FollowerGains(0.9, 1.6, 5.0, (3.0, 3.0), (0.5, 5.0), k3_min=0.3)
    assert heading_gain(0.0, g) == 0.3
    assert heading_gain(-0.4, g) == pytest.approx(0.8 / np.sqrt(1.6))
    assert heading_gain(10.0, g) == 5.0
    np.testing.assert_allclose(heading_gain(np.array([0.0, 0.4, -0.4, 10.0]), g),
                               [0.3, 0.8 / np.sqrt(1.6), 0.8 / np.sqrt(1.6), 5.0])
    assert heading_gain(0.1, FollowerGains(0.9, 1.6, 5.0, (3.0, 3.0), (0.5, 5.0))) == 5.0
    assert gains().k3_min is not None  # the shipped gains schedule it: the tests above hold V for it
