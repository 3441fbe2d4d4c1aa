"""Golden bags (bags/golden): CI analyses them on every run, and re-runs their scenarios."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import swarm

from bringup_scripts.bringup import topology_file
from bringup_scripts.report import golden
from bringup_scripts.report.metrics import compute


def _stored(name: str) -> dict:
    return json.loads((golden.GOLDEN_DIR / f"{name}.json").read_text())


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_report_of_each_golden_bag_is_unchanged(name: str) -> None:
    stored, now = _stored(name), json.loads(json.dumps(compute(golden.GOLDEN_DIR / name)))
    stored.pop("bag"), now.pop("bag")
    diffs = golden.metric_differences(stored, now)
    assert not diffs, "the metrics changed (refresh on purpose with `make golden`):\n" + "\n".join(diffs)


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_each_golden_bag_keeps_the_readme_promises(name: str) -> None:
    """Absolute bounds, not a comparison with itself: a refresh cannot bless a broken law."""
    assert golden.broken_promises(name, _stored(name)) == []
    assert golden.broken_promises(name, compute(golden.GOLDEN_DIR / name)) == []


def test_a_broken_promise_is_named() -> None:
    metrics = _stored("triangle")
    metrics["leader_rmse_m"] = 0.2
    metrics["follower_rmse_after_10s_m"]["f2"] = 0.06
    metrics["slip_settling_time_s"]["f3"] = None  # never within 2 %
    broken = golden.broken_promises("triangle", metrics)
    assert len(broken) == 3, broken
    assert any("leader_rmse_m = 0.2" in b for b in broken)
    assert any("follower_rmse_after_10s_m.f2 = 0.06" in b for b in broken)
    assert any("slip_settling_time_s.f3 = None" in b for b in broken)
    del metrics["observer_error"]  # a metric that is missing breaks its promise too
    assert len(golden.broken_promises("triangle", metrics)) == 3 + 3 * 3  # 3 followers, 3 promises


def test_refresh_refuses_a_run_that_breaks_a_promise(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """``make golden`` on a broken law writes nothing and says which promise broke."""
    real = golden.GOLDEN_DIR
    monkeypatch.setattr(golden, "GOLDEN_DIR", tmp_path / "golden")
    monkeypatch.setattr(golden, "record", lambda name, out_dir, domain_id=None: Path(
        shutil.copytree(real / name, out_dir / name)))
    import bringup_scripts.report.metrics as report

    true_compute = report.compute
    monkeypatch.setattr(report, "compute", lambda bag: {**true_compute(bag), "leader_rmse_m": 0.5})
    with pytest.raises(golden.GoldenError, match="leader_rmse_m = 0.5 breaks"):
        golden.refresh()
    assert not list((tmp_path / "golden").glob("*")), "a refused refresh wrote something"
    monkeypatch.setattr(report, "compute", true_compute)
    written = golden.refresh()  # the real metrics keep every promise: both scenarios written
    assert {p.name for p in written} == {"leader", "leader.json", "triangle", "triangle.json"}


def test_metric_comparison_has_tolerances_and_still_sees_a_change() -> None:
    stored = _stored("triangle")
    rounded = json.loads(json.dumps(stored))
    rounded["leader_rmse_m"] *= 1 + 3e-16  # another CPU's last bit
    rounded["observer_error"]["f1"]["heading_rad_rms_after_2s"] += 1e-18
    assert golden.metric_differences(stored, rounded) == []
    changed = json.loads(json.dumps(stored))
    changed["follower_rmse_m"]["f1"] *= 1 + 1e-6  # (the ordered observer's errors may be 0)
    changed["formation_settling_time_s"]["f2"] = None
    diffs = golden.metric_differences(stored, changed)
    assert len(diffs) == 2 and {d.split(":")[0] for d in diffs} == {
        ".formation_settling_time_s.f2", ".follower_rmse_m.f1"}, diffs


def test_series_comparison_has_tolerances_and_still_sees_a_change(
        monkeypatch: pytest.MonkeyPatch) -> None:
    t = np.arange(0.0, 10.0, 0.02)
    base = {"/f1/odom": np.column_stack([t, np.sin(t), 1e3 + np.cos(t)])}
    fresh = {"/f1/odom": base["/f1/odom"] * (1 + 1e-13)}
    series = {Path("golden"): base, Path("fresh"): fresh}
    monkeypatch.setattr(golden, "compared_series", lambda bag: series[bag])
    assert golden.differences(Path("golden"), Path("fresh")) == []
    fresh["/f1/odom"] = base["/f1/odom"].copy()
    fresh["/f1/odom"][300, 1] += 1e-6
    assert golden.differences(Path("golden"), Path("fresh")) == [
        "/f1/odom: differs by 1e-06 first near t = 6.00 s"]


@pytest.mark.graph
@pytest.mark.xdist_group("fresh_triangle")  # the triangle's run is tests/conftest.py's, shared
@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_fresh_lockstep_run_equals_its_golden_bag(tmp_path: Path, domain_id: int, name: str,
                                                  request: pytest.FixtureRequest) -> None:
    fresh = (request.getfixturevalue("fresh_triangle") if name == "triangle" else
             golden.record(name, tmp_path, domain_id))
    diffs = golden.differences(golden.GOLDEN_DIR / name, fresh)
    assert not diffs, "results changed (refresh on purpose with `make golden`):\n" + "\n".join(diffs)
    assert golden.broken_promises(name, compute(fresh)) == []


@pytest.mark.graph
def test_the_comparison_catches_a_changed_gain(tmp_path: Path, domain_id: int) -> None:
    data = yaml.safe_load(topology_file.resolve("triangle.yaml").read_text())
    data.setdefault("defaults", {})["follower"] = {"k1": 1.0}  # 0.9 in the golden run
    path = tmp_path / "triangle.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = swarm("run", str(path), "--duration", "5", "--lockstep", "--out", str(tmp_path),
                 "--name", "changed", "--quiet", domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    diffs = golden.differences(golden.GOLDEN_DIR / "triangle", tmp_path / "changed", until_s=5.0)
    assert any(d.startswith("/f1/odom") for d in diffs)
    assert not any(d.startswith("/leader/odom") for d in diffs)  # the leader did not change


def test_golden_bags_stay_small() -> None:
    total = sum(p.stat().st_size for p in golden.GOLDEN_DIR.rglob("*") if p.is_file())
    assert total < 5 * 1024 * 1024


def test_report_with_plots_on_a_golden_bag_writes_every_figure(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """swarm report --plots, through the CLI's entry point; how each figure renders is judged in
    tests/test_plots.py, so here they are not rasterised."""
    from matplotlib.figure import Figure

    from bringup_scripts import cli

    monkeypatch.setattr(Figure, "savefig", lambda self, path, **_: Path(path).write_bytes(b"png"))
    assert cli.main(["report", str(golden.GOLDEN_DIR / "triangle"), "--plots", str(tmp_path)]) == 0
    assert "tracking RMSE" in capsys.readouterr().out
    expected = {"trajectories", "tracking_error", "velocities", "slip", "observer_errors",
                "formation_errors", "control_inputs"}
    written = {p.stem for p in tmp_path.glob("*.png")}
    assert written == expected
    summary = (tmp_path / "summary.md").read_text()
    assert all(f"{name}.png" in summary for name in expected)
