"""Slip learnt from a noisy pose source (issue 18, item 2): 10 mm / 20 mrad of pose noise, the
triangle in lockstep; the declared noise sets the identification's window and gates
(swarm_ros.params.for_a_noisy_source)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import swarm

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import plan, topology_file
from swarm_ros import params

NOISE = {"pose_noise_m": 0.01, "heading_noise_rad": 0.02, "seed": 3}


def _noisy(tmp_path: Path, extra: dict | None = None) -> Path:
    raw = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    raw.setdefault("defaults", {})["sensing"] = NOISE
    raw["defaults"].update(extra or {})
    raw["name"] = "noisy"
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_declared_noise_sets_the_identification_and_an_override_wins(tmp_path: Path) -> None:
    nodes = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load(_noisy(tmp_path)))}
    assert nodes["/leader/leader_controller"]["identification_time_s"] == 1.0
    assert nodes["/f2/follower_node"]["identification_min_travel_m"] == pytest.approx(0.05)
    clean = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load("triangle.yaml"))}
    assert "identification_time_s" not in clean["/leader/leader_controller"]
    mine = _noisy(tmp_path, {"leader": {"identification_time_s": 0.5}})
    nodes = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load(mine))}
    assert nodes["/leader/leader_controller"]["identification_time_s"] == 0.5
    assert params.for_a_noisy_source("leader", topology_file.load("triangle.yaml").leader.sensing,
                                     {}) == {}


@pytest.mark.graph
def test_every_estimate_is_within_3_percent_by_5_s_with_noisy_poses(tmp_path: Path,
                                                                     domain_id: int) -> None:
    proc = swarm("run", str(_noisy(tmp_path)), "--lockstep", "--duration", "12", "--out",
                 str(tmp_path), "--name", "noisy", "--quiet", domain=domain_id, timeout=240)
    assert proc.returncode == 0, proc.stderr
    estimates: dict[str, list[tuple[float, float, float]]] = {}
    for m in read_messages(tmp_path / "noisy"):
        if m.topic.endswith("/slip_estimate"):
            stamp = m.message.header.stamp
            estimates.setdefault(m.topic.split("/")[1], []).append(
                (stamp.sec + stamp.nanosec * 1e-9, m.message.vector.x, m.message.vector.y))
    assert set(estimates) == {"leader", "f1", "f2", "f3"}
    for robot, rows in estimates.items():
        a = np.array(rows)
        late = a[a[:, 0] >= 5.0, 1:]
        assert len(late) > 300, robot
        worst = float(np.max(np.abs(late / 1.5 - 1.0)))  # every wheel slips 1.5 in triangle.yaml
        assert worst < 0.03, (robot, worst)
