"""The leader law against what its proof promises (SPEC 2), without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.kinematics import ConstantSlip, WheelGeometry
from formation_core.leader import (
    LeaderGains,
    LeaderMode,
    lateral_weight,
    leader_law,
    tracking_error,
)
from formation_core.profiles import ProfileKind, VelocityProfile
from formation_core.simulate import simulate_leader
from swarm_ros.params import LEADER_CONTROLLER, leader_gains, node_defaults

GEOMETRY = WheelGeometry(0.05, 0.10, 200.0)
PAPER_REFERENCE = VelocityProfile(ProfileKind.COSINE, v_amp=3.25, v_freq=0.55, w_amp=1.5,
                                  w_freq=0.5)
FORWARD_REFERENCE = VelocityProfile(ProfileKind.COSINE, v_amp=0.5, v_freq=0.55, v_offset=1.0,
                                    w_amp=0.5, w_freq=0.5)
START_REF = (0.0, 0.0, np.pi / 6)
START_ROBOT = (0.2, 0.15, np.pi / 6)
SLIP = ConstantSlip(1.5, 1.5)


def shipped_gains() -> LeaderGains:
    return leader_gains(node_defaults(LEADER_CONTROLLER))


# Simulated seconds of the 1 kHz runs that check V2's sign. 15 s hold the forward reference's
# whole decay (V2 falls by 0.17 by then, 0.19 by 30 s) and three reversals of the paper's
# (v_r = 3.25 cos(0.55 t) crosses zero at 2.9, 8.6 and 14.3 s); the printed law's V2 first
# rises at 5.1 s there. Each second costs about 0.5 s of CPU.
V2_CHECK_S = 15.0


def near_continuous(profile: VelocityProfile, mode: LeaderMode, duration: float = 30.0):
    """The closed loop at 1 kHz: close enough to continuous time to check a derivative's sign."""
    return simulate_leader(profile, START_REF, START_ROBOT, shipped_gains(), mode, GEOMETRY,
                           duration, SLIP, control_period_s=1e-3, plant_substep_s=1e-3)


@pytest.mark.parametrize("mode", [LeaderMode.PAPER, LeaderMode.ADAPTIVE])
def test_v2_never_increases_while_the_reference_drives_forward(mode: LeaderMode) -> None:
    run = near_continuous(FORWARD_REFERENCE, mode, V2_CHECK_S)
    assert run.reference_velocity[:, 0].min() > 0
    steps = np.diff(run.lyapunov_v2)
    assert steps.max() <= 1e-6, f"V2 rose by {steps.max():.3g}"
    assert run.lyapunov_v1_rate.max() <= 0.0
    assert run.lyapunov_v2[-1] < run.lyapunov_v2[0] - 0.1


def test_printed_law_loses_its_guarantee_when_the_reference_reverses() -> None:
    run = near_continuous(PAPER_REFERENCE, LeaderMode.PAPER)
    assert run.reference_velocity[:, 0].min() < 0
    assert np.diff(run.lyapunov_v2).max() > 1e-3  # V2 rises: the -v_r y_e sin(alpha) term
    assert 1.0 < run.rmse_m < 2.5  # the paper reports 1.7571 for this scenario


def test_reversible_law_keeps_v2_non_increasing_on_the_paper_reference() -> None:
    run = near_continuous(PAPER_REFERENCE, LeaderMode.ADAPTIVE, V2_CHECK_S)
    assert run.reference_velocity[:, 0].min() < 0  # the reference did reverse
    steps = np.diff(run.lyapunov_v2)
    assert steps.max() <= 1e-6, f"V2 rose by {steps.max():.3g} at t={run.time_s[steps.argmax()]}"
    assert run.lyapunov_v1_rate.max() <= 1e-12


def test_reversible_lyapunov_rate_is_non_positive_for_both_signs_of_v_r() -> None:
    rng = np.random.default_rng(3)
    gains = shipped_gains()
    for _ in range(2000):
        error = rng.normal(0, 1.0, size=3)
        v_r, w_r, v_r_dot = rng.normal(0, 3.0), rng.normal(0, 1.0), rng.normal(0, 2.0)
        cmd = leader_law(error, v_r, w_r, v_r_dot, gains, LeaderMode.ADAPTIVE, 0.1)
        assert cmd.lyapunov_v1_rate <= 1e-12
        assert abs(cmd.kappa) <= gains.k0
    kappa, _ = lateral_weight(-2.0, 0.0, gains, LeaderMode.ADAPTIVE)
    assert kappa < 0  # the sign follows v_r


def test_v1_rate_matches_the_time_derivative_along_the_closed_loop() -> None:
    """The analytic V1' of the docstring is the real derivative (catches a wrong feedforward)."""
    gains = shipped_gains()
    rng = np.random.default_rng(11)
    dt = 1e-6
    for _ in range(200):
        pose = np.array([*rng.normal(0, 0.5, 2), rng.uniform(-np.pi, np.pi)])
        ref = pose + np.array([*rng.normal(0, 0.3, 2), rng.normal(0, 0.4)])
        t = rng.uniform(0, 20)
        v_r, w_r, v_r_dot, _ = PAPER_REFERENCE.evaluate(t)
        err = tracking_error(pose, ref)
        cmd = leader_law(err, v_r, w_r, v_r_dot, gains, LeaderMode.ADAPTIVE, 0.1)
        # move robot with (v_d, w_d) and reference with (v_r, w_r) for dt; evaluate V1 again
        def moved(p, v, w):
            return p + dt * np.array([v * np.cos(p[2]), v * np.sin(p[2]), w])
        v_r2, _, v_r_dot2, _ = PAPER_REFERENCE.evaluate(t + dt)
        err2 = tracking_error(moved(pose, cmd.v_desired, cmd.omega_desired), moved(ref, v_r, w_r))
        cmd2 = leader_law(err2, v_r2, w_r, v_r_dot2, gains, LeaderMode.ADAPTIVE, 0.1)
        numeric = (cmd2.lyapunov_v1 - cmd.lyapunov_v1) / dt
        assert numeric == pytest.approx(cmd.lyapunov_v1_rate, abs=2e-3 + 1e-3 * abs(numeric))


def test_slip_estimate_converges_to_the_true_slip_at_the_node_rate() -> None:
    """At 50 Hz, as the nodes run, with the shipped gains and ZOH compensation."""
    run = simulate_leader(PAPER_REFERENCE, START_REF, START_ROBOT, shipped_gains(),
                          LeaderMode.ADAPTIVE, GEOMETRY, 60.0, SLIP, control_period_s=0.02,
                          zoh_compensation=True)
    late = run.time_s >= 20.0
    np.testing.assert_allclose(run.slip_estimate[late], 1.5, rtol=0.02)
    assert run.rmse_m <= 0.05


def test_fixed_mode_does_not_adapt_and_tracks_worse() -> None:
    common = dict(control_period_s=0.02, zoh_compensation=True)
    fixed = simulate_leader(PAPER_REFERENCE, START_REF, START_ROBOT, shipped_gains(),
                            LeaderMode.FIXED, GEOMETRY, 30.0, SLIP, **common)
    adaptive = simulate_leader(PAPER_REFERENCE, START_REF, START_ROBOT, shipped_gains(),
                               LeaderMode.ADAPTIVE, GEOMETRY, 30.0, SLIP, **common)
    assert np.all(fixed.slip_estimate == 1.0)
    assert fixed.rmse_m > 2 * adaptive.rmse_m


def test_phi0_is_smooth_through_phi_zero() -> None:
    gains = shipped_gains()
    # theta_e = -alpha makes Phi = 0 exactly: the law must stay finite and continuous there
    y = 0.3
    alpha = np.arctan(gains.k0 * y / np.sqrt(1 + y * y))
    outs = [leader_law([0.0, y, -alpha + d], 1.0, 0.0, 0.0, gains, LeaderMode.PAPER, 0.1)
            for d in (-1e-9, 0.0, 1e-9)]
    values = [o.omega_desired for o in outs]
    assert np.all(np.isfinite(values))
    assert max(values) - min(values) < 1e-6


@pytest.mark.parametrize("field,value", [("k0", 1.5), ("k10", 0.0), ("k20", -1.0),
                                         ("reverse_smoothing_m_s", 0.0)])
def test_bad_gains_are_rejected(field: str, value: float) -> None:
    kwargs = dict(k0=0.9, k10=10.0, k20=5.0, adaptation_gain=(1.0, 1.0), slip_bounds=(0.5, 5.0),
                  reverse_smoothing_m_s=0.2)
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        LeaderGains(**kwargs)
