"""The distributed observer against what its proof promises (SPEC 3), without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core.kinematics import WheelGeometry, unicycle_step
from formation_core.observer import (
    LeaderEstimate,
    ObserverGains,
    _decay_saturated,
    euler_step_printed,
    from_leader_state,
    observer_step,
)
from formation_core.topology import RobotSpec, Role, Topology

PAPER = ObserverGains(theta=1.0, alpha1=800.0, beta1=20.0, alpha2=250.0, beta2=20.0)
H_STEP = 0.02  # the node's period at 50 Hz


def topology(n: int, edges: list[tuple[str, str]]) -> Topology:
    wheel = WheelGeometry(0.05, 0.1)
    robots = [RobotSpec("leader", Role.LEADER, (0, 0, 0), (1, 1), wheel)]
    robots += [RobotSpec(f"f{k}", Role.FOLLOWER, (0, 0, 0), (1, 1), wheel, offset=(0, 0))
               for k in range(1, n + 1)]
    return Topology("t", "", 1.0, 50.0, tuple(robots), tuple(edges))


def test_h_is_positive_definite_for_connected_undirected_graphs_with_a_pin() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(2, 9))
        # a random spanning tree plus random extra undirected edges, one or more pins
        edges = []
        for k in range(2, n + 1):
            j = int(rng.integers(1, k))
            edges += [(f"f{j}", f"f{k}"), (f"f{k}", f"f{j}")]
        for _ in range(int(rng.integers(0, n))):
            a, b = rng.choice(np.arange(1, n + 1), 2, replace=False)
            edges += [(f"f{a}", f"f{b}"), (f"f{b}", f"f{a}")]
        pins = rng.choice(np.arange(1, n + 1), int(rng.integers(1, n + 1)), replace=False)
        edges += [("leader", f"f{p}") for p in pins]
        topo = topology(n, sorted(set(edges)))
        h = topo.pinning_matrix()
        assert topo.is_undirected()
        np.testing.assert_allclose(h, h.T)
        assert np.linalg.eigvalsh(h).min() > 1e-9
    # and without a pin H is singular: the property needs the leader
    unpinned = topology(3, [("f1", "f2"), ("f2", "f1"), ("f2", "f3"), ("f3", "f2")])
    assert np.linalg.eigvalsh(unpinned.pinning_matrix()).min() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("e0", [0.5, -0.5, 0.004, -3.0])
def test_saturated_decay_is_the_exact_solution(e0: float) -> None:
    a, b, d, h = 1600.0, 20.0, 2.0, 0.02
    e = e0
    n = 200_000
    for _ in range(n):  # fine RK-free Euler: dt = 1e-7, a dt = 1.6e-4
        e += h / n * (-a * e - b * np.clip(d * e, -1, 1))
    assert _decay_saturated(e0, a, b, d, h) == pytest.approx(e, abs=1e-9)
    # slower gains, where the affine phase lasts the whole step
    assert _decay_saturated(3.0, 1.0, 20.0, 1.0, 0.02) == pytest.approx(
        (3.0 + 20.0) * np.exp(-0.02) - 20.0, rel=1e-12)


def leader_trajectory(t: float) -> LeaderEstimate:
    """A leader on a circle at constant v, omega (a ramp-free exact test case)."""
    v, w = 0.8, 0.5
    pose = unicycle_step([0.0, 0.0, 0.3], v, w, t)
    return from_leader_state(t, pose, v, w)


def run_triangle(step, steps: int, initial: LeaderEstimate):
    """Triangle graph (leader -> f1 -> f2 -> f3 -> f1), one period of delay per hop, as the nodes."""
    neighbours = {1: [3], 2: [1], 3: [2]}
    est = {i: initial for i in (1, 2, 3)}
    errors = []
    for k in range(1, steps + 1):
        t = k * H_STEP
        leader_prev = leader_trajectory(t - H_STEP)
        new = {}
        for i in (1, 2, 3):
            heard = [(1.0, est[j]) for j in neighbours[i]]
            if i == 1:
                heard.append((1.0, leader_prev))
            new[i] = step(est[i], heard, PAPER, t)
        est = new
        truth = leader_trajectory(t).as_array()
        errors.append([np.abs(est[i].as_array() - truth) for i in (1, 2, 3)])
    return np.array(errors)  # (steps, 3 followers, 5)


def test_observer_converges_at_the_paper_gains_and_the_node_step() -> None:
    start = LeaderEstimate(0.0, (1.0, -1.0, 2.0), (0.0, 0.0, 0.0), -0.5, 0.0, 1.5, 0.0)
    errors = run_triangle(observer_step, 1000, start)  # 20 s
    final = errors[-50:]
    assert np.all(np.isfinite(errors))
    assert final[..., :2].max() < 1e-3  # position, m
    assert final[..., 3].max() < 1e-3  # v
    assert final[..., 4].max() < 1e-3  # omega
    # and the position error decays: each 5 s window is smaller than the one before
    windows = [errors[k:k + 250, :, :2].max() for k in range(0, 1000, 250)]
    assert all(b < a for a, b in zip(windows, windows[1:], strict=False))


def test_printed_observer_under_explicit_euler_diverges_at_the_paper_gains() -> None:
    start = LeaderEstimate(0.0, (0.1, 0.0, 0.3), (0.0, 0.0, 0.0), 0.7, 0.0, 0.5, 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        errors = run_triangle(euler_step_printed, 40, start)
    assert not np.all(np.isfinite(errors[-1])) or errors[-1, :, 3].max() > 1e3


def test_a_lone_observer_coasts_along_its_rates() -> None:
    est = leader_trajectory(0.0)
    coasted = observer_step(est, [], PAPER, 0.5)
    assert coasted.stamp_s == 0.5
    # second order over half a second of a 0.8 m/s, 0.5 rad/s arc: within 1 cm, not standing still
    np.testing.assert_allclose(coasted.pose[:2], leader_trajectory(0.5).pose[:2], atol=1e-2)
    assert np.hypot(coasted.pose[0] - est.pose[0], coasted.pose[1] - est.pose[1]) > 0.35


def test_carry_is_second_order_in_pose() -> None:
    est = leader_trajectory(0.0)
    for h in (0.02, 0.04):
        err = np.abs(np.asarray(est.carried_to(h).pose) - leader_trajectory(h).pose).max()
        assert err < 0.5 * 0.8 * 0.5**2 * h**3  # third-order remainder of the arc
