"""The plant satisfies SPEC 1 exactly: wheel map, slip, arcs, limits."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.kinematics import (
    ConstantSlip,
    KinematicsError,
    PlantState,
    WheelGeometry,
    body_to_wheels,
    clamp_wheel_speeds,
    compensated_twist,
    integrate_plant,
    unicycle_step,
    wheels_to_body,
)

GEOMETRY = WheelGeometry(0.05, 0.10, 200.0)
RNG = np.random.default_rng(7)


def test_body_velocities_follow_the_slip_model_of_spec_1() -> None:
    for _ in range(50):
        u = RNG.uniform(-40, 40, size=2)
        mu = RNG.uniform(1.0, 3.0, size=2)
        v, w = wheels_to_body(u, GEOMETRY, mu)
        r, big_r = GEOMETRY.radius_m, GEOMETRY.half_track_m
        assert v == pytest.approx(r / 2 * (u[0] / mu[0] + u[1] / mu[1]), rel=1e-12)
        assert w == pytest.approx(r / (2 * big_r) * (u[1] / mu[1] - u[0] / mu[0]), rel=1e-12)


def test_no_slip_inverse_round_trips() -> None:
    v, w = 0.7, -1.3
    u = body_to_wheels(v, w, GEOMETRY)
    np.testing.assert_allclose(u, [(v - 0.1 * w) / 0.05, (v + 0.1 * w) / 0.05])
    np.testing.assert_allclose(wheels_to_body(u, GEOMETRY), (v, w), rtol=1e-12)


def test_compensated_twist_makes_the_wheels_spin_at_mu_hat_times_nominal() -> None:
    mu_hat = np.array([1.4, 1.9])
    v_cmd, w_cmd = compensated_twist(0.5, 0.8, mu_hat, GEOMETRY)
    np.testing.assert_allclose(
        body_to_wheels(v_cmd, w_cmd, GEOMETRY), mu_hat * body_to_wheels(0.5, 0.8, GEOMETRY)
    )
    # ... so a plant whose true slip equals mu_hat moves exactly as asked.
    np.testing.assert_allclose(
        wheels_to_body(body_to_wheels(v_cmd, w_cmd, GEOMETRY), GEOMETRY, mu_hat), (0.5, 0.8)
    )


def test_arc_step_is_exact_against_fine_euler() -> None:
    pose = np.array([0.3, -0.2, 2.9])
    exact = unicycle_step(pose, 1.2, 0.9, 1.7)
    fine = pose.copy()
    n = 200_000
    for _ in range(n):
        fine = fine + 1.7 / n * np.array([1.2 * np.cos(fine[2]), 1.2 * np.sin(fine[2]), 0.9])
    np.testing.assert_allclose(exact[:2], fine[:2], atol=1e-5)
    assert np.angle(np.exp(1j * (exact[2] - fine[2]))) == pytest.approx(0.0, abs=1e-6)
    # straight line limit
    np.testing.assert_allclose(unicycle_step([0, 0, 0], 2.0, 0.0, 0.5), [1.0, 0.0, 0.0])


def test_plant_integration_is_exact_for_constant_inputs_whatever_the_substep() -> None:
    u = body_to_wheels(0.6, 0.4, GEOMETRY) * np.array([1.5, 1.2])
    slip = ConstantSlip(1.5, 1.2)
    start = PlantState(pose=np.array([0.0, 0.0, 0.3]), time_s=0.0)
    coarse = integrate_plant(start, u, slip, GEOMETRY, 2.0, max_substep_s=0.5)
    fine = integrate_plant(start, u, slip, GEOMETRY, 2.0, max_substep_s=1e-4)
    np.testing.assert_allclose(coarse.pose, fine.pose, atol=1e-9)
    np.testing.assert_allclose(coarse.pose, unicycle_step([0, 0, 0.3], 0.6, 0.4, 2.0), atol=1e-9)
    assert (coarse.v, coarse.omega) == pytest.approx((0.6, 0.4))


def test_slip_field_is_sampled_per_substep() -> None:
    class Half:
        """Slip 2 on both wheels for t >= 1 s."""

        def ratios(self, t: float, x: float, y: float) -> tuple[float, float]:
            return (1.0, 1.0) if t < 1.0 else (2.0, 2.0)

    u = body_to_wheels(1.0, 0.0, GEOMETRY)
    out = integrate_plant(PlantState(np.zeros(3), 0.0), u, Half(), GEOMETRY, 2.0, 0.01)
    assert out.pose[0] == pytest.approx(1.0 + 0.5, abs=1e-9)


def test_wheel_limit_scales_both_wheels_and_keeps_curvature() -> None:
    u = np.array([300.0, 100.0])
    limited, hit = clamp_wheel_speeds(u, 200.0)
    assert hit
    np.testing.assert_allclose(limited, [200.0, 200.0 / 3.0])
    same, hit = clamp_wheel_speeds([10.0, -20.0], 200.0)
    assert not hit and list(same) == [10.0, -20.0]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_slip_is_rejected(bad: float) -> None:
    with pytest.raises(KinematicsError, match="slip ratio"):
        ConstantSlip(bad, 1.0)


def test_bad_geometry_is_rejected() -> None:
    with pytest.raises(KinematicsError, match="radius_m"):
        WheelGeometry(0.0, 0.1)
