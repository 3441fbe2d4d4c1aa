"""The shipped scenarios in the numpy model (the graph's lockstep timing, tests/test_batch.py
ties it to the graph): slip learnt in seconds (issue 18, item 2), back within 2 % after each slip
change, and a swarm behind a reversing leader (item 5)."""
from __future__ import annotations

import numpy as np
import pytest

from bringup_scripts.bringup import topology_file
from formation_core.swarm_model import SwarmRun, simulate_swarm
from swarm_ros import params


def _settling(name: str, duration: float) -> tuple[SwarmRun, np.ndarray]:
    """The model's run of a shipped scenario, and every robot's true slip at every tick."""
    defaults = {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}
    config = params.swarm_config(topology_file.load(name), defaults)
    run = simulate_swarm(config, duration)
    slip = {r.name: r.slip for r in config.robots}
    truth = np.array([[slip[n].ratios(t, *run.pose[k, i, :2]) for i, n in enumerate(run.names)]
                      for k, t in enumerate(run.time_s)])
    return run, truth


SHIPPED = topology_file.shipped_names()


@pytest.mark.parametrize("name", SHIPPED)
def test_every_estimate_is_within_one_percent_by_three_seconds(name: str) -> None:
    run, truth = _settling(name, 8.0)
    late = run.time_s >= 3.0
    error = np.abs(run.slip_estimate / truth - 1.0)[late]
    worst = error.max(axis=(0, 2))
    assert np.all(worst < 0.01), dict(zip(run.names, worst.round(4)))


def test_patches_estimates_are_back_within_two_percent_within_a_second() -> None:
    run, truth = _settling("patches.yaml", 50.0)
    error = np.abs(run.slip_estimate / truth - 1.0).max(axis=-1)  # (ticks, robots)
    for r, name in enumerate(run.names):
        changes = np.flatnonzero(np.any(np.diff(truth[:, r], axis=0) != 0.0, axis=-1)) + 1
        assert changes.size >= 2, name  # the robot crossed a patch's edge
        for a, b in zip(changes, [*changes[1:], len(error)]):
            settled = (run.time_s[a:b] - run.time_s[a] >= 1.0)
            # patches.yaml shares a slip map: the last estimate before a change may be on its
            # way to the next ground's already (fed forward half a period ahead of the crossing)
            last = run.slip_estimate[b - 1, r]
            ahead = b < len(error) and bool(np.all(np.abs(last - truth[b, r])
                                                   < np.abs(last - truth[a, r])))
            judged = error[a:b, r][settled][:-1] if ahead else error[a:b, r][settled]
            assert np.all(judged < 0.02), (name, run.time_s[a])


def test_every_follower_behind_a_reversing_leader_is_within_5_cm_by_10_s() -> None:
    run, _ = _settling("reverse.yaml", 20.0)
    for i, name in enumerate(run.names[1:], start=1):
        slot = run.pose[:, 0, :2] + run.offset_world[:, i]
        error = np.hypot(*(slot - run.pose[:, i, :2]).T)
        assert error[0] > 0.15, name  # it starts off its slot
        assert error[run.time_s >= 10.0].max() < 0.05, (name, error[run.time_s >= 10.0].max())
