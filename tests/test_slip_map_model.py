"""The shared slip map's targets (issue 28, item 6) in the numpy model, which is the lockstep
graph tick for tick (tests/test_slip_map_graph.py ties them), against ground truth:
``patches.yaml`` (it shares maps as shipped), a second run from the first run's merged map, and a
map that lies (the wet patch gone from the ground) against no map at all. ``swarm bench
slip-map`` measures the same through the graph, from bags, with the swarm alone beside them."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bringup_scripts.bringup import topology_file
from formation_core import slipmap
from formation_core.batch import BatchStepper, runs_of
from formation_core.scenario import SwarmConfig
from formation_core.slipmap import SlipMap
from swarm_ros import params
from tests.tools.batch_runs import shifted_runs

pytestmark = pytest.mark.xdist_group("slip_map_model")  # one worker computes the runs once
DURATION_S = 52.0  # the last follower is back from the sand patch (x in [12, 15]) by 50 s
LATE_S = 10.0


def _config() -> SwarmConfig:
    defaults = {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}
    return params.swarm_config(topology_file.load("patches.yaml"), defaults)


def _without_wet(config: SwarmConfig) -> SwarmConfig:
    robots = tuple(dataclasses.replace(r, slip=dataclasses.replace(
        r.slip, patches=tuple(p for p in r.slip.patches if p[4:] != (1.2, 1.9))))
        for r in config.robots)
    return dataclasses.replace(config, robots=robots)


def _run(config: SwarmConfig) -> tuple[BatchStepper, dict[str, float]]:
    stepper = BatchStepper(runs_of(config), DURATION_S, record=True)
    for k in range(stepper.ticks):
        stepper.step(k)
    rec = stepper.recorded
    t = np.arange(stepper.ticks) * stepper.period_s
    pose, offset, ref = rec["pose"][0], rec["offset_world"][0], rec["reference_pose"]
    slot = np.hypot(*np.moveaxis(pose[:, :1, :2] + offset[:, 1:] - pose[:, 1:, :2], -1, 0))
    late = t >= LATE_S
    lead = np.hypot(*(pose[:, 0, :2] - ref[:, :2]).T)
    slip = config.robots[0].slip
    inside = np.array([any(p[0] <= x <= p[1] and p[2] <= y <= p[3] for p in slip.patches)
                       for x, y in pose[:, 0, :2]]) & late
    return stepper, {"worst_slot_m": float(slot[late].max()),
                     "rmse_m": float(np.sqrt(np.mean(slot[late] ** 2))),
                     "leader_in_patches_m": float(lead[inside].max())}


def _saved(stepper: BatchStepper) -> SlipMap:
    """The run's merged map as ``--save-slip-map`` keeps it: every robot's, measured before 0."""
    m, t = stepper.state.maps.map, DURATION_S
    out = SlipMap(*(a[0, 0] for a in m))
    for r in range(1, m.slip.shape[1]):
        out = slipmap.merge(out, SlipMap(*(a[0, r] for a in m)), t, slipmap.MapGrid().drift_per_s)
    return out._replace(stamp=out.stamp - t)


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, float]]:
    shipped = _config()
    assert shipped.slip_map is not None  # patches.yaml shares maps as shipped
    alone = dataclasses.replace(shipped, slip_map=None)
    first, figures = _run(shipped)
    saved = _saved(first)
    out = {"map": figures,
           "saved": _run(dataclasses.replace(shipped, slip_map_known=saved))[1],
           "lie_no_map": _run(_without_wet(alone))[1],
           "lie_saved": _run(dataclasses.replace(_without_wet(shipped), slip_map_known=saved))[1]}
    for name, f in out.items():
        print(name, {k: round(v, 5) for k, v in f.items()})
    return out


def test_followers_hold_their_slots_through_the_patches_with_a_shared_map(runs) -> None:
    assert runs["map"]["worst_slot_m"] <= 0.02
    assert runs["map"]["rmse_m"] <= 0.010
    # (alone, the followers meet each patch unprepared: 2.5 cm, 0.0102 m; swarm bench slip-map)


def test_a_saved_map_prepares_the_leader_too(runs) -> None:
    assert runs["saved"]["leader_in_patches_m"] <= 0.005
    assert runs["saved"]["leader_in_patches_m"] < runs["map"]["leader_in_patches_m"]
    assert runs["saved"]["worst_slot_m"] <= 0.02


def test_a_map_that_lies_costs_no_more_than_no_map(runs) -> None:
    lie, alone = runs["lie_saved"], runs["lie_no_map"]
    assert lie["worst_slot_m"] <= alone["worst_slot_m"]
    assert lie["rmse_m"] <= alone["rmse_m"]


def test_the_batch_keeps_a_map_per_run() -> None:
    """Two runs of the first 16 s of patches.yaml (into the wet patch), the second starting
    elsewhere: each run of the batch is its own model run, maps included (one step, written
    once), and the map acts in both."""
    config = _config()
    batch = shifted_runs(config, (0.3, -0.2, 0.1), 16.0)
    alone = shifted_runs(dataclasses.replace(config, slip_map=None), (0.3, -0.2, 0.1), 16.0)
    for b in range(2):  # each run's followers met the wet patch with the map's slip
        assert not np.array_equal(alone.recorded["slip_estimate"][b],
                                  batch.recorded["slip_estimate"][b])
