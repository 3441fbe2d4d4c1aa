"""The slip map through the real graph (issue 28): in lockstep the swarm is the numpy model tick
for tick, maps included (one step, written once); a run's merged map saved, and a run of another
topology started from it; a neighbour's malformed, absurd or foreign map refused and counted."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import topology_file
from bringup_scripts.report.metrics import load_series
from bringup_scripts.testing import run_swarm
from formation_core import slipmap
from formation_core.batch import BatchStepper, runs_of
from swarm_ros import convert, dds, params

pytestmark = pytest.mark.graph
# into the wet patch: the leader crosses it at 12.3 s, f1 and f3 at 13.6 s (fed forward), f2 at
# 14.14 s. There the graph and the model part, with or without maps (so already at ff33a95): from
# 11.46 s they differ by 6e-8 m, and f2's crossing falls on a plant substep that rounding puts on
# the other side of x = 4 (1.5 mm later on). Hence 14.1 s, and 1e-6 instead of 1e-9.
DURATION_S = 14.1
ATOL = 1e-6


def _last_maps(bag: Path) -> dict[str, object]:
    last = {}
    for m in read_messages(bag, [f"/{r}/slip_map" for r in ("leader", "f1", "f2", "f3")]):
        last[m.topic.split("/")[1]] = m.message
    return last


def test_lockstep_with_maps_is_the_model_and_its_merged_map_is_saved(tmp_path: Path,
                                                                      domain_id: int) -> None:
    saved = tmp_path / "patches.slip_map.json"
    bag = run_swarm("patches.yaml", tmp_path, DURATION_S, name="maps", domain_id=domain_id,
                    extra=("--save-slip-map", str(saved)))
    defaults = {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}
    config = params.swarm_config(topology_file.load("patches.yaml"), defaults)
    stepper = BatchStepper(runs_of(config), DURATION_S, record=True)
    for k in range(stepper.ticks):
        stepper.step(k)
    series = load_series(bag.bag_dir)
    for k, name in enumerate(stepper.layout.robots):
        odom = series[f"/{name.name}/odom"]
        np.testing.assert_allclose(odom[:, 1:4], stepper.recorded["pose"][0, :, k], atol=ATOL,
                                   err_msg=name.name)
    # what each robot published last is the model's last published map, cell for cell
    last = _last_maps(bag.bag_dir)
    assert set(last) == {"leader", "f1", "f2", "f3"}
    for k, robot in enumerate(r.name for r in stepper.layout.robots):
        msg = last[robot]
        assert convert.stamp_ns(msg.header.stamp) / 1e9 == pytest.approx(stepper.state.published_s[k])
        model = slipmap.cells_of(slipmap.SlipMap(*(a[0, k] for a in stepper.state.published)))
        assert [c.index for c in msg.cells] == list(model.index), robot
        np.testing.assert_allclose([[c.slip_left, c.slip_right] for c in msg.cells], model.slip,
                                   atol=ATOL, err_msg=robot)
    # and the feed-forward acted: f1 met the wet patch with the leader's slip
    f1 = series["/f1/slip_estimate"]
    entry = f1[(f1[:, 0] > 13.0) & (f1[:, 0] < 14.1)]
    jump = np.flatnonzero(np.abs(np.diff(entry[:, 1])) > 0.2)
    assert jump.size == 1 and abs(entry[jump[0] + 1, 1] - 1.2) < 0.01, entry[:, 1]
    # the followers know the wet patch (x in [4, 8]) from the leader's map: f3 hears only f2
    wet = [c for c in last["f3"].cells if 4.0 < c.x < 8.0]
    assert wet and all(abs(c.slip_left - 1.2) < 0.02 and abs(c.slip_right - 1.9) < 0.02 for c in wet)
    assert "refused_inputs" not in bag.metrics  # nothing refused in a clean run
    data = json.loads(saved.read_text())
    assert data["format"] == "swarm slip map 1" and len(data["cells"]) >= len(last["f1"].cells)
    assert all(a >= 0.0 for c in data["cells"] for a in c["age_s"] if a is not None)


def _saved_map(path: Path) -> Path:
    """A saved map (the default grid) of three cells around the triangle's start."""
    grid = slipmap.MapGrid()
    m = slipmap.empty_map(grid)
    for x, y, mu in ((0.5, 0.5, 1.7), (1.5, 0.5, 1.8), (-0.5, -0.5, 1.6)):
        c = grid.cell_of(x, y)
        m.slip[c], m.variance[c], m.stamp[c] = mu, 1e-4, -5.0
    from swarm_ros.slip_map import save

    save(path, m, grid, 0.0)
    return path


def test_a_saved_map_starts_every_robot_of_a_topology_without_a_map_section(
        tmp_path: Path, domain_id: int) -> None:
    saved = _saved_map(tmp_path / "three.json")
    bag = run_swarm("triangle.yaml", tmp_path, 1.0, name="from_saved", domain_id=domain_id,
                    extra=("--slip-map", str(saved)))
    copy = yaml.safe_load((bag.bag_dir / "swarm_topology.yaml").read_text())
    assert copy["slip_map"]["file"] == str(saved.resolve()) and copy["slip_map"]["cell_m"] == 1.0
    first = {}
    for m in read_messages(bag.bag_dir, [f"/{r}/slip_map" for r in ("leader", "f1", "f2", "f3")]):
        first.setdefault(m.topic.split("/")[1], m.message)
    assert set(first) == {"leader", "f1", "f2", "f3"}
    for robot, msg in first.items():
        known = {(c.x, c.y): (c.slip_left, c.measured_left_s) for c in msg.cells}
        assert known[(0.5, 0.5)] == (1.7, -5.0) and known[(1.5, 0.5)][0] == 1.8, robot


@pytest.mark.parametrize("change, said", [
    ({"format": "something else"}, "not a slip map"),
    ({"cell_m": 0.5}, "is not the topology's slip_map"),  # patches.yaml's cells are 1 m
    ({"cells": [{"cell": 99999, "x": 0, "y": 0, "slip": [1.5, 1.5], "variance": [1e-4, 1e-4],
                 "age_s": [1.0, 1.0]}]}, "cell indices"),
    ({"cells": [{"cell": 5, "x": 0, "y": 0, "slip": [50.0, 1.5], "variance": [1e-4, 1e-4],
                 "age_s": [1.0, 1.0]}]}, "outside the slip bounds"),
])
def test_a_saved_map_that_cannot_be_used_is_refused_in_one_line(tmp_path: Path, change: dict,
                                                                 said: str) -> None:
    path = _saved_map(tmp_path / "three.json")
    data = json.loads(path.read_text())
    data.update(change)
    path.write_text(json.dumps(data))
    out = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "run", "patches.yaml",
                          "--slip-map", str(path), "--out", str(tmp_path), "--lockstep",
                          "--duration", "0.5"],
                         capture_output=True, text=True, env=dds.environment(0), timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and said in lines[0] and lines[0].startswith("swarm: error: "), lines
    assert not list(tmp_path.glob("patches_*"))  # nothing ran


def test_a_neighbour_s_bad_maps_are_refused_and_counted(domain_id: int) -> None:
    """A follower hearing the leader's maps: a malformed, an absurd, a foreign-grid and a future
    map are refused (counted on refused_maps), a good one is taken."""
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import SlipMap as SlipMapMsg

    from follower_node.node import FollowerNode
    from swarm_ros.slip_map import to_message
    from tests.test_observer_node import matched, running

    grid = slipmap.MapGrid()
    good_map = slipmap.empty_map(grid)
    c = grid.cell_of(0.5, 0.5)
    good_map.slip[c], good_map.variance[c], good_map.stamp[c] = 1.6, 1e-4, 0.5

    def message(t_s: float, **changes: object) -> SlipMapMsg:
        msg = to_message(good_map, grid, int(t_s * 1e9))
        for key, value in changes.items():
            if key.startswith("c_"):  # a field of the first cell
                setattr(msg.cells[0], key[2:], value)
            else:
                setattr(msg, key, value)
        return msg

    with running(lambda context: FollowerNode(namespace="f1", context=context, parameter_overrides=[
            Parameter("use_sim_time", value=True), Parameter("slip_map_cell_m", value=1.0),
            Parameter("slip_map_neighbours", value=["leader"])])) as (node, feeder, executor):
        clock = feeder.create_publisher(Clock, "/clock", 10)
        maps = feeder.create_publisher(SlipMapMsg, "/leader/slip_map", 10)
        matched(executor, [maps, clock], "follower")
        clock.publish(Clock(clock=convert.to_stamp(1_000_000_000)))
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        bad = [message(1.0, c_slip_left=float("nan")), message(1.0, c_slip_left=80.0),
               message(1.0, c_variance_right=-1.0), message(1.0, c_index=10**6),
               message(1.0, cell_m=0.5), message(1.0, c_measured_left_s=9.0),
               message(30.0)]
        for msg in bad:
            maps.publish(msg)
        maps.publish(message(1.0))
        deadline = time.monotonic() + 10
        while (node._map.refused < len(bad) or not node._map._pending) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert node._map.refused == len(bad)
        assert len(node._map._pending) == 1  # the good one, merged at the next step


@pytest.mark.parametrize("counts, said", [([[0.5, 3.0, 0.0, 0.0], [0.9, 7.0, 0.0, 0.0]], 7), ([], None)])
def test_the_report_counts_refused_maps(counts: list, said: int | None) -> None:
    from bringup_scripts.report.metrics import refused_inputs

    series = {"/f1/refused_maps": np.array(counts).reshape(-1, 4)}
    got = refused_inputs(series, ["leader", "f1"])
    assert got == ({"f1": {"refused_maps": said}} if said else {})
