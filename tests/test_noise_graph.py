"""Slip learnt from a noisy pose source (issue 24): 10 mm / 20 mrad of pose noise on every robot
of the triangle, in lockstep, with the defaults of a clean source (nobody declares the noise: the
identifier estimates it)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import swarm

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import plan, topology_file

NOISE = {"pose_noise_m": 0.01, "heading_noise_rad": 0.02, "seed": 3}


def _noisy(tmp_path: Path, extra: dict | None = None) -> Path:
    raw = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    raw.setdefault("defaults", {})["sensing"] = NOISE
    raw["defaults"].update(extra or {})
    raw["name"] = "noisy"
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_simulated_noise_is_not_a_declaration_and_an_override_fixes_it(tmp_path: Path) -> None:
    """The sim's noise is the sim's: the controllers estimate it online with the same defaults
    as for a clean source (issue 24, item 2); a controller override still fixes it."""
    noisy = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load(_noisy(tmp_path)))}
    clean = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load("triangle.yaml"))}
    for label in ("/leader/leader_controller", "/f2/follower_node"):
        assert noisy[label] == clean[label], label
        assert "pose_source_noise_m" not in noisy[label]
    mine = _noisy(tmp_path, {"leader": {"pose_source_noise_m": 0.01}})
    nodes = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load(mine))}
    assert nodes["/leader/leader_controller"]["pose_source_noise_m"] == 0.01
    assert "/leader/slip_uncertainty" in plan.recorded_topics(topology_file.load(mine))


@pytest.mark.graph
def test_every_estimate_is_within_2_percent_from_5_s_with_noisy_poses(tmp_path: Path,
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
        assert worst < 0.02, (robot, worst)
    noise = [m.message.vector for m in read_messages(tmp_path / "noisy")
             if m.topic == "/f2/pose_noise"]
    assert len(noise) >= 10 and noise[-1].z == 0.0  # estimated, not declared
    assert noise[-1].x == pytest.approx(0.01, rel=0.15)
    assert noise[-1].y == pytest.approx(0.02, rel=0.15)
