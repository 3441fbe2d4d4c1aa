"""The controller and observer steps (formation_core.steps): what each promises, on one robot and
on a batch, and that the model takes them whole (the follower's dead zone included)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation_core.follower import FollowerGains, FollowerMode
from formation_core.kinematics import ConstantSlip, WheelGeometry
from formation_core.leader import LeaderGains, LeaderMode
from formation_core.observer import LeaderEstimate, ObserverGains, from_leader_state
from formation_core.scenario import RobotConfig, SwarmConfig
from formation_core.steps import MAX_STEP_S, follower_step, leader_step, observe
from formation_core.swarm_model import simulate_swarm
from formation_core.topology import Role

GEOMETRY = WheelGeometry(0.05, 0.1)
FGAINS = FollowerGains(0.9, 1.6, 5.0, (0.5, 0.5), (0.2, 3.0))
LGAINS = LeaderGains(0.5, 1.0, 2.0, (0.5, 0.5), (0.2, 3.0), 0.05)


def _follower(pose, target, mu=(1.2, 0.9), **kw):
    args = dict(gains=FGAINS, mode=FollowerMode.ADAPTIVE, geometry=GEOMETRY, horizon_s=0.01,
                dt_s=0.02, adapt=True)
    args.update(kw)
    return follower_step(np.asarray(mu), np.asarray(pose), 0.3, 0.1, np.asarray(target), 0.4, 0.05,
                         **args)


def test_a_follower_step_adapts_inside_the_dead_zone_only() -> None:
    near = _follower((0.0, 0.0, 0.1), (0.3, 0.2, 0.0), max_error_m=1.0)
    far = _follower((0.0, 0.0, 0.1), (1.5, 0.2, 0.0), max_error_m=1.0)
    assert not np.array_equal(near.next_slip_estimate, near.slip_estimate)
    assert np.array_equal(far.next_slip_estimate, far.slip_estimate)
    off = _follower((0.0, 0.0, 0.1), (1.5, 0.2, 0.0), max_error_m=0.0)  # 0: no dead zone
    assert not np.array_equal(off.next_slip_estimate, off.slip_estimate)


@pytest.mark.parametrize("case", ["fixed", "no period", "gap", "overridden"])
def test_a_step_does_not_adapt_where_it_may_not(case: str) -> None:
    kw = {"fixed": dict(mode=FollowerMode.FIXED), "no period": dict(dt_s=0.0),
          "gap": dict(dt_s=MAX_STEP_S * 1.5), "overridden": dict(adapt=False)}[case]
    step = _follower((0.0, 0.0, 0.1), (0.3, 0.2, 0.0), **kw)
    assert np.array_equal(step.next_slip_estimate, step.slip_estimate)
    assert step.finite()


def test_the_adaptation_is_projected_on_the_bounds() -> None:
    step = _follower((0.0, 0.0, 0.5), (0.3, 0.2, -0.5), mu=(0.2, 3.0), dt_s=MAX_STEP_S)
    low, high = FGAINS.slip_bounds
    assert np.all((step.next_slip_estimate >= low) & (step.next_slip_estimate <= high))
    assert not np.array_equal(step.next_slip_estimate, step.slip_estimate)


def test_the_command_compensates_with_the_estimate() -> None:
    ones = _follower((0.0, 0.0, 0.1), (0.3, 0.2, 0.0), mu=(1.0, 1.0), adapt=False)
    slipping = _follower((0.0, 0.0, 0.1), (0.3, 0.2, 0.0), mu=(2.0, 2.0), adapt=False)
    assert slipping.v_command == pytest.approx(2.0 * ones.v_command, rel=1e-12)
    assert slipping.omega_command == pytest.approx(2.0 * ones.omega_command, rel=1e-12)


def test_a_step_on_a_batch_is_the_step_of_each_robot() -> None:
    rng = np.random.default_rng(3)
    b = 6
    pose = rng.normal(0.0, 0.5, (b, 3))
    target = pose + rng.normal(0.0, 0.8, (b, 3))
    mu = rng.uniform(0.5, 2.0, (b, 2))
    v, w, tv, tw = (rng.normal(0.0, 0.3, b) for _ in range(4))
    horizon = np.where(np.arange(b) % 2 == 0, 0.01, 0.0)
    adapt = np.arange(b) % 3 != 0
    batch = follower_step(mu, pose, v, w, target, tv, tw, gains=FGAINS, mode=FollowerMode.ADAPTIVE,
                          geometry=GEOMETRY, horizon_s=horizon, dt_s=0.02, adapt=adapt,
                          max_error_m=0.9)
    for k in range(b):
        one = follower_step(mu[k], pose[k], float(v[k]), float(w[k]), target[k], float(tv[k]),
                            float(tw[k]), gains=FGAINS, mode=FollowerMode.ADAPTIVE, geometry=GEOMETRY,
                            horizon_s=float(horizon[k]), dt_s=0.02, adapt=bool(adapt[k]),
                            max_error_m=0.9)
        np.testing.assert_allclose(batch.next_slip_estimate[k], one.next_slip_estimate, rtol=1e-12)
        np.testing.assert_allclose([batch.v_command[k], batch.omega_command[k]],
                                   [one.v_command, one.omega_command], rtol=1e-12, atol=1e-15)


def test_the_leader_step_never_adapts_open_loop_or_fixed() -> None:
    args = (np.array([1.3, 0.8]), np.array([0.0, 0.1, 0.2]), 0.3, 0.0, np.zeros(3), 0.4, 0.1, 0.0)
    kw = dict(gains=LGAINS, geometry=GEOMETRY, horizon_s=0.01, dt_s=0.02, adapt=True)
    adaptive = leader_step(*args, mode=LeaderMode.ADAPTIVE, **kw)
    assert not np.array_equal(adaptive.next_slip_estimate, adaptive.slip_estimate)
    for mode in (LeaderMode.OPEN_LOOP, LeaderMode.FIXED, LeaderMode.PAPER_FIXED):
        step = leader_step(*args, mode=mode, **kw)
        assert np.array_equal(step.next_slip_estimate, step.slip_estimate), mode
    open_loop = leader_step(*args, mode=LeaderMode.OPEN_LOOP, **kw)
    assert open_loop.law is None
    assert open_loop.v_command == pytest.approx(0.4 * (1.3 + 0.8) / 2.0, rel=0.05)


def test_a_non_finite_command_is_said() -> None:
    step = _follower((0.0, 0.0, math.nan), (0.3, 0.2, 0.0))
    assert not step.finite()


def _estimate(t: float, x: float) -> LeaderEstimate:
    return from_leader_state(t, np.array([x, 0.0, 0.0]), 0.5, 0.0, 0.0, 0.0)


def test_observe_starts_steps_restarts_and_refuses() -> None:
    gains = ObserverGains(1.0, 800.0, 20.0, 250.0, 20.0)
    assert observe(None, [], gains, 0.02) is None
    first = observe(None, [(1.0, _estimate(0.0, 1.0)), (1.0, _estimate(0.0, 3.0))], gains, 0.02)
    assert first is not None and first.pose[0] == pytest.approx(2.0 + 0.5 * 0.02)
    stepped = observe(first, [(1.0, _estimate(0.02, 1.01))], gains, 0.04)
    assert stepped is not None and stepped.stamp_s == pytest.approx(0.04)
    restarted = observe(first, [(1.0, _estimate(1.0, 5.0))], gains, 1.02, restart_after_s=0.5)
    assert restarted is not None and restarted.pose[0] == pytest.approx(5.0 + 0.5 * 0.02)
    broken = LeaderEstimate(0.02, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 0.0, 0.0, 0.0)
    assert observe(broken, [(1.0, _estimate(0.02, 1.0))], gains, 0.04) is None


def _one_follower(max_error_m: float) -> SwarmConfig:
    leader = RobotConfig("leader", Role.LEADER, (0.0, 0.0, 0.0), GEOMETRY, ConstantSlip(1.0, 1.0),
                         leader_mode=LeaderMode.OPEN_LOOP, leader_gains=LGAINS)
    follower = RobotConfig(
        "f1", Role.FOLLOWER, (-3.0, 0.0, 0.0), GEOMETRY, ConstantSlip(1.4, 1.4),
        follower_gains=FGAINS, offset=(-0.5, 0.0),
        observer_gains=ObserverGains(1.0, 800.0, 20.0, 250.0, 20.0),
        adaptation_max_error_m=max_error_m)
    return SwarmConfig((leader, follower), (("leader", "f1"),), None, (0.0, 0.0, 0.0), 50.0)


def test_the_model_holds_the_follower_dead_zone() -> None:
    """The dead zone was the node's alone; the model now takes the same step: a follower 2.5 m
    from its slot does not adapt until it is within 1 m."""
    with_zone = simulate_swarm(_one_follower(1.0), 1.0)
    without = simulate_swarm(_one_follower(0.0), 1.0)
    assert np.all(with_zone.slip_estimate[:, 1] == 1.0)
    assert np.any(without.slip_estimate[:, 1] != 1.0)


def test_the_papers_baseline_is_the_printed_law_without_adaptation() -> None:
    """paper_fixed: the printed law (constant k0, even reversing) believing mu_hat = 1."""
    from formation_core.leader import believes_unit_slip, lateral_weight

    assert believes_unit_slip(LeaderMode.PAPER_FIXED) and believes_unit_slip(LeaderMode.FIXED)
    assert not believes_unit_slip(LeaderMode.ADAPTIVE) and not believes_unit_slip(LeaderMode.PAPER)
    assert lateral_weight(-0.5, 0.0, LGAINS, LeaderMode.PAPER_FIXED) == (LGAINS.k0, 0.0)
    args = (np.ones(2), np.array([0.0, 0.1, 0.2]), -0.3, 0.0, np.zeros(3), -0.4, 0.1, 0.0)
    kw = dict(gains=LGAINS, geometry=GEOMETRY, horizon_s=0.0, dt_s=0.02, adapt=True)
    printed = leader_step(*args, mode=LeaderMode.PAPER_FIXED, **kw)
    assert np.array_equal(printed.next_slip_estimate, np.ones(2))
    reference = leader_step(*args, mode=LeaderMode.PAPER, **kw)  # the same law, adapting
    assert printed.v_command == pytest.approx(reference.law.v_desired, rel=1e-12)  # mu_hat = 1
    assert not np.array_equal(reference.next_slip_estimate, np.ones(2))
