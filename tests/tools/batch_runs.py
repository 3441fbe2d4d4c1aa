"""A batch of two runs whose second starts elsewhere, each run checked to be its own model run
(tests/test_model_refusals.py, tests/test_slip_map_model.py)."""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from formation_core.batch import runs_of, simulate_batch
from formation_core.scenario import SwarmConfig
from formation_core.swarm_model import simulate_swarm


def shifted_runs(config: SwarmConfig, shift: tuple[float, float, float], duration_s: float) -> Any:
    """The recorded batch of two runs of ``config``, the second's robots started ``shift``
    (x, y, theta) away, after asserting that each run's poses and slip estimates are the model's
    for its own start, to the bit."""
    shifted = runs_of(config).initial_pose + np.array([[[0.0, 0.0, 0.0]], [list(shift)]])
    batch = simulate_batch(runs_of(config, 2, initial_pose=shifted), duration_s, record=True)
    for b in range(2):
        robots = tuple(dataclasses.replace(r, initial_pose=tuple(shifted[b, k]))
                       for k, r in enumerate(config.robots))
        model = simulate_swarm(dataclasses.replace(config, robots=robots), duration_s)
        np.testing.assert_array_equal(batch.recorded["pose"][b], model.pose)
        np.testing.assert_array_equal(batch.recorded["slip_estimate"][b], model.slip_estimate)
    return batch
