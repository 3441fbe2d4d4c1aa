"""Golden bags (bags/golden): CI analyses them on every run, and re-runs their scenarios."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import swarm

from bringup_scripts import golden, topology_file
from bringup_scripts.report import compute

pytestmark = pytest.mark.graph


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_report_of_each_golden_bag_is_unchanged(name: str) -> None:
    stored = json.loads((golden.GOLDEN_DIR / f"{name}.json").read_text())
    now = json.loads(json.dumps(compute(golden.GOLDEN_DIR / name)))
    stored.pop("bag"), now.pop("bag")
    assert now == stored, "the metrics changed: refresh on purpose with `make golden`"


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_fresh_lockstep_run_equals_its_golden_bag(tmp_path: Path, domain_id: int,
                                                  name: str) -> None:
    fresh = golden.record(name, tmp_path, domain_id)
    diffs = golden.differences(golden.GOLDEN_DIR / name, fresh)
    assert not diffs, "results changed (refresh on purpose with `make golden`):\n" + "\n".join(diffs)


def test_the_comparison_catches_a_changed_gain(tmp_path: Path, domain_id: int) -> None:
    data = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    data.setdefault("defaults", {})["follower"] = {"k1": 1.0}  # 0.9 in the golden run
    path = tmp_path / "triangle.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = swarm("run", str(path), "--duration", "10", "--lockstep", "--out", str(tmp_path),
                 "--name", "changed", "--quiet", domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    diffs = golden.differences(golden.GOLDEN_DIR / "triangle", tmp_path / "changed")
    assert any(d.startswith("/f1/odom") for d in diffs)
    assert not any(d.startswith("/leader/odom") for d in diffs)  # the leader did not change


def test_golden_bags_stay_small() -> None:
    total = sum(p.stat().st_size for p in golden.GOLDEN_DIR.rglob("*") if p.is_file())
    assert total < 5 * 1024 * 1024


def test_report_with_plots_on_a_golden_bag_writes_every_figure(tmp_path: Path,
                                                               domain_id: int) -> None:
    proc = swarm("report", str(golden.GOLDEN_DIR / "triangle"), "--plots", str(tmp_path),
                 domain=domain_id, timeout=180)
    assert proc.returncode == 0, proc.stderr
    expected = {"trajectories", "tracking_error", "velocities", "slip", "observer_errors",
                "formation_errors", "control_inputs"}
    written = {p.stem for p in tmp_path.glob("*.png")}
    assert written == expected
    summary = (tmp_path / "summary.md").read_text()
    assert all(f"{name}.png" in summary for name in expected)
