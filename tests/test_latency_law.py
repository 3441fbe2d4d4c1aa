"""Latency, carried forward (issue 18, item 3): a late pose predicted to now with the commands
sent since and the slip estimate (formation_core.kinematics.predict_pose), without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.kinematics import (
    ConstantSlip,
    PlantState,
    WheelGeometry,
    held_wheels,
    integrate_plant,
    predict_pose,
)

GEOMETRY = WheelGeometry(0.05, 0.10, 200.0)


def test_a_late_pose_is_carried_to_now_exactly_with_the_true_slip() -> None:
    """Commands change every 20 ms; a pose 100 ms old, carried forward with the five commands
    held since and mu_hat = mu, is the plant's pose now (up to rounding)."""
    rng = np.random.default_rng(5)
    mu = (1.4, 1.7)
    state = PlantState(np.array([0.3, -0.2, 0.4]), 0.0)
    commands, poses = [], [(0.0, state.pose.copy())]
    for k in range(20):
        wheels = rng.uniform(2.0, 12.0, 2)
        commands.append((k * 0.02, wheels))
        state = integrate_plant(state, wheels, ConstantSlip(*mu), GEOMETRY, (k + 1) * 0.02, 1e-3)
        poses.append(((k + 1) * 0.02, state.pose.copy()))
    measured_s, measured = poses[15]
    now_s, truth = poses[20]
    predicted, v, omega = predict_pose(measured, measured_s, now_s, commands, mu, GEOMETRY)
    np.testing.assert_allclose(predicted, truth, atol=1e-12)
    stale = np.hypot(*(measured[:2] - truth[:2]))
    assert stale > 0.01  # 100 ms of motion: what the prediction removed
    wrong_slip, _, _ = predict_pose(measured, measured_s, now_s, commands, (1.0, 1.0), GEOMETRY)
    assert np.hypot(*(wrong_slip[:2] - truth[:2])) > 1e-3  # the slip estimate matters


def test_no_latency_is_no_change() -> None:
    pose = np.array([1.0, 2.0, 0.5])
    same, _, _ = predict_pose(pose, 3.0, 3.0, [(2.9, (5.0, 5.0))], (1.5, 1.5), GEOMETRY)
    np.testing.assert_array_equal(same, pose)


def test_held_wheels_average_the_commands_over_an_interval() -> None:
    commands = [(0.0, (2.0, 4.0)), (0.02, (6.0, 8.0)), (0.04, (0.0, 0.0))]
    np.testing.assert_allclose(held_wheels(commands, 0.01, 0.03), [4.0, 6.0])
    np.testing.assert_allclose(held_wheels(commands, 0.0, 0.02), [2.0, 4.0])
    assert held_wheels(commands, 0.05, 0.05).tolist() == [0.0, 0.0]
    np.testing.assert_allclose(held_wheels(commands, 0.03, 0.06), [2.0, 8.0 / 3.0])
    assert held_wheels(commands, -1.0, 0.0) == pytest.approx([0.0, 0.0])
