"""Slip identification from motion (formation_core.adaptation, beyond the paper): what its
argument promises, and the settling it buys on the shipped scenarios (numpy model, lockstep)."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.adaptation import (
    IdentifierGains,
    SlipEvidence,
    gather_evidence,
    identified,
    wheel_travel,
)
from formation_core.kinematics import unicycle_step
from swarm_ros import params

GAINS = IdentifierGains(0.15, 0.5, 0.01)


def test_the_error_of_the_estimate_never_grows() -> None:
    """With constant slip the residual is (mu - mu_hat) G, so one step maps the error e to
    e (1 - gamma G^2 / (G^2 + g0^2)): a contraction for 0 < gamma <= 1, whatever G."""
    rng = np.random.default_rng(7)
    mu = rng.uniform(0.6, 4.0, (4000, 2))
    hat = rng.uniform(0.6, 4.0, (4000, 2))
    g = rng.normal(0.0, 0.05, (4000, 2)) * rng.choice([0.0, 0.1, 1.0, 10.0], (4000, 2))
    for gamma in (0.05, 0.5, 1.0):
        gains = IdentifierGains(0.15, gamma, 0.01)
        new = identified(hat, mu * g, g, gains, (0.5, 5.0))
        before, after = np.abs(mu - hat), np.abs(mu - new)
        assert np.all(after <= before * (1.0 + 1e-12) + 1e-15)
        expected = (mu - hat) * (1.0 - gamma * g * g / (g * g + 0.01 ** 2))
        np.testing.assert_allclose(mu - new, expected, rtol=1e-9, atol=1e-12)
    still = identified(hat, mu * 0.0, g * 0.0, GAINS, (0.5, 5.0))  # no travel: nothing learnt
    np.testing.assert_array_equal(still, hat)


def test_the_projection_keeps_the_estimate_in_its_bounds() -> None:
    new = identified(np.array([4.9, 0.6]), np.array([10.0, 0.0]), np.array([1.0, 1.0]),
                     IdentifierGains(0.15, 1.0, 0.01), (0.5, 5.0))
    assert np.all((new >= 0.5) & (new <= 5.0))


@pytest.mark.parametrize("v, omega", [(0.3, 0.0), (0.4, 1.5), (-0.5, 0.7), (0.0, 2.0)])
def test_wheel_travel_is_exact_on_an_arc(v: float, omega: float) -> None:
    start = np.array([0.3, -1.2, 2.9])
    end = unicycle_step(start, v, omega, 0.02)
    np.testing.assert_allclose(wheel_travel(start, end, 0.1),
                               [(v - 0.1 * omega) * 0.02, (v + 0.1 * omega) * 0.02], atol=1e-13)


def test_constant_slip_is_read_from_one_period() -> None:
    """C = mu G over a period of an arc: the sums give the slip exactly."""
    mu = np.array([1.5, 1.9])
    wheels = np.array([8.0, 9.5])  # commanded [rad/s]
    r, big_r, h = 0.05, 0.1, 0.02
    ground = r * wheels / mu
    v, omega = 0.5 * (ground[0] + ground[1]), (ground[1] - ground[0]) / (2.0 * big_r)
    start = np.array([0.0, 0.0, 0.4])
    evidence = SlipEvidence(np.zeros(2), np.zeros(2), start, wheels)
    commanded, measured = gather_evidence(evidence, unicycle_step(start, v, omega, h), h, r, big_r,
                                          GAINS)
    np.testing.assert_allclose(commanded / measured, mu, rtol=1e-12)


def test_identification_is_a_parameter() -> None:
    leader = params.node_defaults(params.LEADER_CONTROLLER)
    assert params.identifier_gains(leader) == GAINS
    assert params.identifier_gains({**leader, "identification_gain": 0.0}) is None
