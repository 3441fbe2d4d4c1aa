"""Latency, survived (issue 18, item 3), through the graph in lockstep: poses 100 ms late, stamped
when they were measured or on arrival with the latency known, carried forward to now by the
controllers (formation_core.steps.LatePoses) and the observers; judged against ground_truth."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from conftest import swarm

from bringup_scripts.bringup import topology_file
from formation_core.topology import TopologyError


def _triangle(tmp_path: Path, name: str, sensing: dict) -> Path:
    raw = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    raw.setdefault("defaults", {})["sensing"] = sensing
    raw["name"] = name
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_the_file_says_how_poses_are_stamped(tmp_path: Path) -> None:
    topo = topology_file.load(_triangle(tmp_path, "m", {"delay_s": 0.1, "stamp": "measurement"}))
    assert all(r.sensing.stamp_measurement and r.sensing.latency_s == 0.0 for r in topo.robots)
    known = topology_file.load(_triangle(tmp_path, "a", {"delay_s": 0.1, "latency_s": 0.1}))
    assert all(not r.sensing.stamp_measurement and r.sensing.latency_s == 0.1 for r in known.robots)
    for bad, message in (({"stamp": "later"}, "must be one of"),
                         ({"stamp": "measurement", "latency_s": 0.1}, "stamps on arrival")):
        with pytest.raises(TopologyError, match=message):
            topology_file.load(_triangle(tmp_path, "bad", bad))
    raw = yaml.safe_load(_triangle(tmp_path, "s", {"stamp": "measurement"}).read_text())
    raw["safety"] = {"min_separation_m": 0.3}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(TopologyError, match="safety filter"):
        topology_file.load(tmp_path / "s.yaml")


@pytest.mark.graph
@pytest.mark.parametrize("sensing", [{"delay_s": 0.1, "stamp": "measurement"},
                                     {"delay_s": 0.1, "latency_s": 0.1}],
                         ids=["measurement stamps", "arrival stamps, latency known"])
def test_the_triangle_holds_formation_with_100_ms_of_pose_latency(
        tmp_path: Path, domain_id: int, sensing: dict) -> None:
    """Unannounced, 100 ms of latency made this loop unstable (formation 4.19 m after 10 s)."""
    import json

    path = _triangle(tmp_path, "late", sensing)
    proc = swarm("run", str(path), "--lockstep", "--duration", "20", "--out", str(tmp_path),
                 "--name", "late", "--json", "--quiet", domain=domain_id, timeout=240)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert metrics["formation_rmse_after_10s_m"] <= 0.03, metrics["formation_rmse_after_10s_m"]
    assert metrics["leader_rmse_m"] <= 0.05
