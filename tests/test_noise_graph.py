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
from bringup_scripts.bench import noise as noise_bench
from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.testing import SwarmBag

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
    sigma = [m.message.vector for m in read_messages(tmp_path / "noisy")
             if m.topic == "/f2/slip_uncertainty"]
    assert 110 <= len(sigma) <= 125 and 0.0 < sigma[-1].x < 0.03 and sigma[-1].z == 0.5  # 10 Hz


def _scenario_bag(tmp_path: Path, kind: str, domain_id: int, duration: float) -> Path:
    name, data = noise_bench.scenario(kind, 0.003, 0.005)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = swarm("run", str(path), "--lockstep", "--duration", str(duration), "--out",
                 str(tmp_path), "--name", name, "--quiet", domain=domain_id, timeout=240)
    assert proc.returncode == 0, proc.stderr
    return tmp_path / name


@pytest.mark.graph
def test_standing_robots_keep_their_estimates_under_noise(tmp_path: Path, domain_id: int) -> None:
    """Issue 24: a leader and two followers standing in their slots, 3 mm / 5 mrad declared
    nowhere, estimates started at the true 1.5: every estimate within 1 % of where it started
    (at 2b2c52c every one ended at the 0.5 bound)."""
    bag = SwarmBag(_scenario_bag(tmp_path, "rest", domain_id, 30.0))
    figures = noise_bench.judge(bag, 1.5)
    assert figures["drift_from_start"] < 0.01, figures
    shares = bag.series["/f2/slip_uncertainty"][:, 3]
    assert len(shares) >= 290 and float(shares.max()) == 0.0  # at rest nothing is learnt


@pytest.mark.graph
def test_a_slow_reversing_leader_is_identified_under_noise(tmp_path: Path, domain_id: int) -> None:
    """Issue 24: a leader under 0.08 m/s that stops and reverses, 3 mm / 5 mrad declared nowhere,
    slip 1.4 / 1.6 from estimates of 1.0: every estimate within 3 % of the truth from 10 s on and
    the formation within 2 cm RMS after 10 s, against ground truth."""
    figures = noise_bench.judge(SwarmBag(_scenario_bag(tmp_path, "slow", domain_id, 30.0)), None)
    assert figures["slip_error_after_10s"] < 0.03, figures
    assert figures["formation_rmse_after_10s_m"] < 0.02, figures
