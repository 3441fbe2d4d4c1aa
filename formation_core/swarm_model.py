"""The whole swarm in numpy, tick by tick, with exactly the timing of the ROS graph: the swarm's
tick (:mod:`formation_core.batch`) for a batch of one run.

This is the reference model of the nodes (tests compare the graph's bags against it) and what
``swarm bench observer`` and the rates table run. The tick, its timing and what it does not do
are :mod:`formation_core.batch`'s (its module docstring); each robot's step is the nodes' own
(:mod:`formation_core.steps`). The plants move in the sim's ``plant_substep_s`` pieces, as the
sim node integrates them. A scenario the model does not simulate is refused with one line
(:class:`~formation_core.scenario.ModelError`; ``swarm_ros.params`` refuses a topology's sensing
faults, link faults and external drivers the same way).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_core.batch import BatchError, BatchStepper, runs_of
from formation_core.scenario import ModelError, SwarmConfig

FloatArray = NDArray[np.float64]


@dataclass
class SwarmRun:
    """Sampled run: arrays indexed [tick, robot, ...] in ``names`` order (leader first)."""

    names: list[str]
    time_s: FloatArray
    pose: FloatArray  # (n, R, 3)
    twist: FloatArray  # (n, R, 2): v, omega of the interval that ended at t_k
    slip_estimate: FloatArray  # (n, R, 2)
    estimate: FloatArray  # (n, R, 5): x, y, theta, v, omega (NaN before an observer starts)
    offset_world: FloatArray  # (n, R, 2)
    reference_pose: FloatArray  # (n, 3)
    reference_velocity: FloatArray  # (n, 2)
    lyapunov_v2: FloatArray  # (n,) of the leader
    lyapunov_v1_rate: FloatArray  # (n,)
    extra: dict[str, Any] = field(default_factory=dict)


def simulate_swarm(config: SwarmConfig, duration_s: float) -> SwarmRun:
    """Run the model for ``duration_s``: the tick of :mod:`formation_core.batch` in a loop, for
    one run with the config's slip, modes and initial poses."""
    try:
        stepper = BatchStepper(runs_of(config), duration_s, record=True)
    except BatchError as error:
        raise ModelError(str(error)) from None
    for k in range(stepper.ticks):
        stepper.step(k)
    run = stepper.result()
    rec = run.recorded
    return SwarmRun(run.names, run.time_s, *(rec[key][0] for key in (
        "pose", "twist", "slip_estimate", "estimate", "offset_world")),
        rec["reference_pose"], rec["reference_velocity"], rec["lyapunov_v2"][0],
        rec["lyapunov_v1_rate"][0])
