"""The numpy model simulates what the sim does, or refuses in one line: it never drops silently.

A topology's slip ramps and patches reach the model's plants (as the sim's VaryingSlip); sensing
faults, link faults and external drivers, which the model does not simulate, are refused with one
ModelError; the batch runs varying slip run by run (per-run slip for it is refused: tests/test_batch.py).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts.bringup import topology_file
from bringup_scripts.report import tables
from formation_core.kinematics import ConstantSlip
from formation_core.scenario import ModelError
from formation_core.slip import VaryingSlip
from formation_core.swarm_model import simulate_swarm
from swarm_ros.params import swarm_config
from tests.tools.batch_runs import shifted_runs


def _config(source: str | Path):  # noqa: ANN202 - a SwarmConfig
    return swarm_config(topology_file.load(source), tables.node_defaults())


def _variant(tmp_path: Path, change: dict, robot: dict | None = None) -> Path:
    data = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    data.update(change)
    data["name"] = "variant"
    if robot:
        data["robots"][2].update(robot)  # f2
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_slip_patches_reach_the_models_plants() -> None:
    config = _config("patches.yaml")
    slip = config.robots[2].slip
    assert isinstance(slip, VaryingSlip)
    assert slip.ratios(0.0, 6.0, 0.0) == (1.2, 1.9)  # inside "wet"
    assert slip.ratios(0.0, 0.0, 0.0) == (1.5, 1.5)  # outside every patch
    run = simulate_swarm(config, 24.0)
    k = int(round(22.0 * config.rate_hz))  # t = 22 s: the swarm is in "wet" (x in [4, 8])
    assert 4.0 < run.pose[k, 2, 0] < 8.0
    # f2 adapted to the patch it is in, not to the 1.5 outside it
    np.testing.assert_allclose(run.slip_estimate[k, 2], (1.2, 1.9), rtol=0.05)


def test_a_ramp_reaches_the_model_and_constant_slip_stays_constant(tmp_path: Path) -> None:
    assert isinstance(_config("triangle.yaml").robots[2].slip, ConstantSlip)
    path = _variant(tmp_path, {}, {"slip": {"left": 1.5, "right": 1.5,
                                            "ramp": {"left": 2.0, "right": 1.0, "start_s": 5.0,
                                                     "duration_s": 2.0}}})
    slip = _config(path).robots[2].slip
    assert isinstance(slip, VaryingSlip)
    assert slip.ratios(10.0, 0.0, 0.0) == pytest.approx((2.0, 1.0))


@pytest.mark.parametrize(("change", "robot", "said"), [
    ({}, {"sensing": {"pose_noise_m": 0.01}}, "sensing faults of f2"),
    ({"links": {"drop": 0.2, "seed": 1}}, None, "faults of 4 link(s)"),
    ({}, {"driver": "external"}, "the external driver(s) of f2"),
])
def test_what_the_model_lacks_is_refused_in_one_line(tmp_path: Path, change: dict,
                                                     robot: dict | None, said: str) -> None:
    path = _variant(tmp_path, change, robot)
    with pytest.raises(ModelError) as refused:
        _config(path)
    message = str(refused.value)
    assert said in message and "\n" not in message
    assert message.startswith("variant: the numpy model cannot simulate ")


def test_the_batch_runs_varying_slip_run_by_run() -> None:
    """Every run of a batch drives through the same patches from its own start: each run is its
    own model run (the field is sampled at each run's own position)."""
    batch = shifted_runs(_config("patches.yaml"), (2.0, 0.5, 0.1), 6.0)
    assert not np.array_equal(batch.recorded["slip_estimate"][0], batch.recorded["slip_estimate"][1])
