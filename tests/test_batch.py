"""The batch core (formation_core/batch.py): the swarm model for many runs at once, no ROS.

It must equal the numpy reference model run by run (which the graph reproduces in lockstep), give
the graph's metrics, and back ``swarm tables --fast`` and ``swarm bench batch``.
"""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import swarm

from bringup_scripts.bringup import topology_file
from bringup_scripts.report import golden, tables
from formation_core.batch import BatchError, monte_carlo, runs_of, simulate_batch
from formation_core.follower import FollowerMode, OffsetFrame
from formation_core.kinematics import ConstantSlip
from formation_core.leader import LeaderMode
from formation_core.swarm_model import SwarmConfig, SwarmRun, simulate_swarm
from swarm_ros.params import swarm_config

RECORDED = ("pose", "twist", "slip_estimate", "estimate", "offset_world")
# Tolerance of batch metrics against the graph's (from its bag) [m]. The graph's lockstep bags
# hold poses within 3e-9 m of the numpy model (golden bags: 1.6e-9 m odometry, 2.7e-9 m reference;
# tests/test_swarm_graph.py asserts 1e-9 on triangle), the batch is within 1e-10 m of the model
# (test below), and an RMSE moves by at most the largest change of its per-sample errors, each
# of which moves by at most the sum of the changes of its two positions: <= 2 * (3e-9 + 1e-10).
GRAPH_TOLERANCE_M = 1e-8
METRICS = ("leader_rmse_m", "leader_rmse_after_10s_m", "formation_rmse_m",
           "formation_rmse_after_10s_m")


def config(name: str, **observer: object) -> SwarmConfig:
    defaults = tables.node_defaults()
    defaults["observer"] = {**defaults["observer"], **observer}
    return swarm_config(topology_file.load(name), defaults)


def assert_run_equal(batch: dict[str, np.ndarray], run: int, model: SwarmRun, atol: float) -> None:
    for key in RECORDED:
        got, want = batch[key][run], getattr(model, key)
        assert got.shape == want.shape, key
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=key)
        if atol == 0.0:
            np.testing.assert_array_equal(got, want, err_msg=key)
        else:
            np.testing.assert_allclose(got, want, rtol=0.0, atol=atol, err_msg=key)


# (a) a batch of one is the model


def test_leader_alone_is_the_model_bit_for_bit() -> None:
    cfg = config("leader.yaml")
    batch = simulate_batch(runs_of(cfg), 10.0, record=True, exact_substeps=True)
    assert_run_equal(batch.recorded, 0, simulate_swarm(cfg, 10.0), atol=0.0)


@pytest.mark.parametrize("name", ["triangle.yaml", "pentagon.yaml", "wedge8.yaml"])
def test_a_swarm_in_a_batch_of_one_is_the_model_bit_for_bit(name: str) -> None:
    """With the plant in the model's substeps, observers, controllers and plants give one robot
    and a batch the same bits: the observer's law runs on floats for one robot and on arrays for
    a batch through one implementation, its sums over sources added in the same order."""
    cfg = config(name)
    batch = simulate_batch(runs_of(cfg), 10.0, record=True, exact_substeps=True)
    assert_run_equal(batch.recorded, 0, simulate_swarm(cfg, 10.0), atol=0.0)


def test_triangle_batch_of_one_in_one_arc_is_the_model() -> None:
    """In one arc per period (the default) only the plant's rounding differs: measured 3.3e-13
    here, 2.2e-11 on leader.yaml's 3 m/s leader."""
    cfg = config("triangle.yaml")
    batch = simulate_batch(runs_of(cfg), 10.0, record=True)
    assert_run_equal(batch.recorded, 0, simulate_swarm(cfg, 10.0), atol=1e-10)


@pytest.mark.parametrize("variant", ["printed observer", "leader-frame offsets", "pentagon"])
def test_other_laws_and_graphs_in_a_batch_of_one_are_the_model(variant: str) -> None:
    if variant == "printed observer":
        cfg = config("triangle.yaml", delay_aware=False)
    elif variant == "pentagon":
        cfg = config("pentagon.yaml")  # pinned followers hearing three sources
    else:
        cfg = config("triangle.yaml")
        cfg = dataclasses.replace(cfg, robots=tuple(
            dataclasses.replace(r, offset_frame=OffsetFrame.LEADER) for r in cfg.robots))
    batch = simulate_batch(runs_of(cfg), 4.0, record=True)
    # one arc per period against the model's substeps: rounding only, which the slip identifier
    # reads straight from the pose increments (3.5e-10 measured on leader-frame offsets)
    assert_run_equal(batch.recorded, 0, simulate_swarm(cfg, 4.0), atol=2e-9)


def test_every_run_of_a_batch_is_its_own_model_run() -> None:
    """Per-run slip, modes and initial poses reach the right run and robot."""
    cfg = config("triangle.yaml")
    base = runs_of(cfg, 3)
    rng = np.random.default_rng(4)
    slip = rng.uniform(1.0, 2.0, base.slip.shape)
    adaptive = np.array([[True, True, False, True], [False, False, False, False],
                         [True, False, True, True]])
    pose = base.initial_pose + rng.normal(0.0, 0.1, base.initial_pose.shape)
    runs = runs_of(cfg, 3, slip=slip, adaptive=adaptive, initial_pose=pose)
    batch = simulate_batch(runs, 3.0, record=True)
    for b in range(3):
        robots = []
        for k, r in enumerate(cfg.robots):  # config order: leader first here, as in the batch
            mode = "adaptive" if adaptive[b, k] else "fixed"
            r = dataclasses.replace(r, slip=ConstantSlip(*slip[b, k]),
                                    initial_pose=(pose[b, k, 0], pose[b, k, 1], pose[b, k, 2]))
            robots.append(dataclasses.replace(r, leader_mode=LeaderMode(mode)) if r.leader_gains
                          else dataclasses.replace(r, follower_mode=FollowerMode(mode)))
        model = simulate_swarm(dataclasses.replace(cfg, robots=tuple(robots)), 3.0)
        assert_run_equal(batch.recorded, b, model, atol=1e-10)
        assert batch.names == model.names


# (b) the batch's metrics are the graph's


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_metrics_match_the_graph_of_the_golden_bags(name: str) -> None:
    """bags/golden/*.json: `swarm report` of lockstep graph runs (CI re-runs them)."""
    topology, duration = golden.SCENARIOS[name]
    graph = json.loads((golden.GOLDEN_DIR / f"{name}.json").read_text())
    batch = simulate_batch(runs_of(config(topology)), duration)
    compared = [key for key in METRICS if key in graph]
    assert "leader_rmse_m" in compared
    for key in compared:
        assert getattr(batch, key)[0] == pytest.approx(graph[key], rel=0.0, abs=GRAPH_TOLERANCE_M), key
    for f, follower in enumerate(batch.names[1:]):
        assert batch.follower_rmse_m[0, f] == pytest.approx(graph["follower_rmse_m"][follower], rel=0.0,
                                                            abs=GRAPH_TOLERANCE_M), follower


@pytest.mark.graph
def test_metrics_match_a_fresh_graph_run_at_severe_slip_fixed(tmp_path: Path, domain_id: int) -> None:
    """The per-run parameters of a batch (slip, mode) against the graph running that variant."""
    source = topology_file.resolve("triangle.yaml")
    path = tmp_path / "severe_fixed.yaml"
    path.write_text(yaml.safe_dump(tables.variant(source, (1.7, 2.0), "fixed")))
    proc = swarm("run", str(path), "--duration", "10", "--lockstep", "--json", "--quiet",
                 "--out", str(tmp_path), "--name", "severe_fixed", domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    graph = json.loads(proc.stdout)
    cfg = config("triangle.yaml")
    n = len(cfg.robots)
    batch = simulate_batch(runs_of(cfg, 1, slip=[[(1.7, 2.0)] * n], adaptive=[[False] * n]), 10.0)
    for key in METRICS:
        assert getattr(batch, key)[0] == pytest.approx(graph[key], rel=0.0, abs=GRAPH_TOLERANCE_M), key
    assert batch.leader_rmse_m[0] > 0.05  # fixed mode at severe slip: a real error, not zero


# (c) the benchmark runs in a smoke mode and prints its figure


@pytest.mark.graph
def test_bench_batch_smoke_prints_a_throughput(domain_id: int) -> None:
    proc = swarm("bench", "batch", "--smoke", domain=domain_id, timeout=180)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "OMP_NUM_THREADS=1, OPENBLAS_NUM_THREADS=1, MKL_NUM_THREADS=1" in out
    assert re.search(r"pinned to CPU \d+", out)
    from bringup_scripts.bench.model import SMOKE_SIZES

    rows = re.findall(r"^\| (\w+) \| (\d+) \| (\d+) \| (\d+) \| [\d.]+ s \| [\d.]+ s \| ([\d.e+]+) \|",
                      out, re.M)
    assert [(r[0], int(r[1])) for r in rows] == [(e, n) for e in ("numpy", "compiled") for n in SMOKE_SIZES]
    for _, runs, robots, steps, rate in rows:
        assert int(robots) == 4 * int(runs) and int(steps) == int(robots) * 25  # 0.5 s at 50 Hz
        assert float(rate) > 0.0
    best = re.search(r"^best: ([\d.e+]+) robot-steps/s", out, re.M)
    assert best and float(best.group(1)) == max(float(r[4]) for r in rows)
    for engine in ("numpy", "compiled"):
        got = re.search(rf"^best {engine}: ([\d.e+]+) robot-steps/s", out, re.M)
        assert got and float(got.group(1)) == max(float(r[4]) for r in rows if r[0] == engine)
    assert re.search(r"^compiled kernel of triangle.yaml: \d+ operations per run \(4 robots\) and tick, "
                     r"built in [\d.]+ s", out, re.M)


@pytest.mark.graph
def test_bench_batch_refuses_a_cpu_it_may_not_use(domain_id: int) -> None:
    proc = swarm("bench", "batch", "--smoke", "--cpu", "4096", domain=domain_id, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("swarm: error: --cpu 4096")
    assert len(proc.stderr.strip().splitlines()) == 1


# (d) the fast tables


def parse_tables(text: str) -> dict[str, dict[str, tuple[str, str]]]:
    """{table title: {slip level: (ours fixed, ours adaptive)}}."""
    out: dict[str, dict[str, tuple[str, str]]] = {}
    title = ""
    for line in text.splitlines():
        if line.startswith("Table "):
            title = line.split(":")[0]
            out[title] = {}
        m = re.match(r"^\| (\w+) \(.*?\) \| [\d.]+ \| [\d.]+ \| (.+?) \| (.+?) \|$", line)
        if m:
            out[title][m.group(1)] = (m.group(2), m.group(3))
    return out


@pytest.mark.graph
def test_fast_tables_have_every_row_and_the_batch_numbers(tmp_path: Path, domain_id: int) -> None:
    proc = swarm("tables", "--fast", "--duration", "12", "--out", str(tmp_path), domain=domain_id,
                 timeout=300)
    assert proc.returncode == 0, proc.stderr
    parsed = parse_tables(proc.stdout)
    assert list(parsed) == ["Table 1", "Table 2", "Table 2b"]
    for rows in parsed.values():
        assert list(rows) == list(tables.SLIP_LEVELS)
        assert all(re.fullmatch(r"\d+\.\d{4}", v) for pair in rows.values() for v in pair)
    # the cells are the runs they name: severe slip, both modes, straight from the batch core
    cfg = config("triangle.yaml")
    n = len(cfg.robots)
    runs = runs_of(cfg, 2, slip=[[(1.7, 2.0)] * n] * 2, adaptive=[[False] * n, [True] * n])
    batch = simulate_batch(runs, 12.0)
    for title, key in (("Table 1", "leader_rmse_m"), ("Table 2", "formation_rmse_m"),
                       ("Table 2b", "formation_rmse_after_10s_m")):
        assert parsed[title]["severe"] == tuple(f"{v:.4f}" for v in getattr(batch, key)), title
    assert (tmp_path / "tables_fast.md").read_text() == proc.stdout.rstrip("\n") + "\n"
    assert set(json.loads((tmp_path / "tables_fast.json").read_text())) == {
        f"{lv}/{md}" for lv in tables.SLIP_LEVELS for md in tables.MODES}


@pytest.mark.graph
def test_fast_tables_with_monte_carlo_runs_give_mean_and_spread(tmp_path: Path, domain_id: int) -> None:
    proc = swarm("tables", "--fast", "--runs", "3", "--seed", "7", "--duration", "11", "--out",
                 str(tmp_path), domain=domain_id, timeout=300)
    assert proc.returncode == 0, proc.stderr
    parsed = parse_tables(proc.stdout)
    cells = [v for rows in parsed.values() for pair in rows.values() for v in pair]
    assert len(cells) == 3 * 4 * 2
    matches = [re.fullmatch(r"(\d+\.\d{4}) ± (\d+\.\d{4})", c) for c in cells]
    assert all(matches), cells
    assert max(float(m.group(2)) for m in matches if m) > 0.0  # perturbed runs differ
    assert "mean ± std over 3 Monte Carlo runs per cell, seed 7" in proc.stdout


@pytest.mark.parametrize("args, message", [
    (["--fast", "--runs", "0"], "argument --runs: '0': must be an integer >= 1"),
    (["--runs", "3"], "swarm: error: --runs, --seed and --engine need --fast"),
    (["--fast", "--duration", "-1"], "argument --duration: '-1': must be a number > 0"),
])
@pytest.mark.graph
def test_fast_tables_refuse_bad_input_in_one_line(args: list[str], message: str, domain_id: int) -> None:
    proc = swarm("tables", *args, domain=domain_id, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].endswith(message)
    assert "Traceback" not in proc.stderr


# the batch's own input checks


def test_per_run_parameters_of_the_wrong_shape_are_refused() -> None:
    cfg = config("triangle.yaml")
    with pytest.raises(BatchError, match=r"slip: shape \(3,\) does not broadcast to \(2, 4, 2\)"):
        runs_of(cfg, 2, slip=[1.0, 1.0, 1.0])
    with pytest.raises(BatchError, match="slip: every ratio must be finite and > 0"):
        runs_of(cfg, 2, slip=0.0)
    with pytest.raises(BatchError, match="runs must be >= 1"):
        runs_of(cfg, 0)


def test_a_leader_mode_the_batch_does_not_run_is_refused() -> None:
    cfg = config("leader.yaml")
    paper = dataclasses.replace(cfg, robots=(dataclasses.replace(cfg.robots[0],
                                                                 leader_mode=LeaderMode.PAPER),))
    with pytest.raises(BatchError, match="leader mode 'paper': the batch core runs adaptive and fixed only"):
        runs_of(paper)


def test_monte_carlo_is_seeded_and_perturbs_every_copy() -> None:
    runs = runs_of(config("triangle.yaml"), 2)
    a, b = monte_carlo(runs, 4, seed=3), monte_carlo(runs, 4, seed=3)
    np.testing.assert_array_equal(a.initial_pose, b.initial_pose)
    np.testing.assert_array_equal(a.slip, b.slip)
    assert a.runs == 8
    assert len({tuple(p.ravel()) for p in a.initial_pose}) == 8
    c = monte_carlo(runs, 4, seed=4)
    assert not np.array_equal(a.initial_pose, c.initial_pose)
