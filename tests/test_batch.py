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
from formation_core.scenario import SwarmConfig
from formation_core.swarm_model import SwarmRun, simulate_swarm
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


# (a) every run of a batch is its own model run: the model is the tick for one run, the batch
# the same tick over a run axis; tests/test_swarm_graph.py holds the model to the graph


def _run_of(cfg: SwarmConfig, slip: np.ndarray, adaptive: np.ndarray, pose: np.ndarray) -> SwarmConfig:
    """``cfg`` with one run's slip, modes and initial poses (config order: leader first)."""
    robots = []
    for k, r in enumerate(cfg.robots):
        r = dataclasses.replace(r, slip=ConstantSlip(*slip[k]),
                                initial_pose=(pose[k, 0], pose[k, 1], pose[k, 2]))
        if r.leader_gains:
            adapting = {LeaderMode.ADAPTIVE: LeaderMode.ADAPTIVE, LeaderMode.FIXED: LeaderMode.ADAPTIVE,
                        LeaderMode.PAPER: LeaderMode.PAPER, LeaderMode.PAPER_FIXED: LeaderMode.PAPER}
            fixed = {LeaderMode.ADAPTIVE: LeaderMode.FIXED, LeaderMode.PAPER: LeaderMode.PAPER_FIXED}
            mode = adapting[r.leader_mode] if adaptive[k] else fixed[adapting[r.leader_mode]]
            robots.append(dataclasses.replace(r, leader_mode=mode))
        else:
            robots.append(dataclasses.replace(r, follower_mode=FollowerMode(
                "adaptive" if adaptive[k] else "fixed")))
    return dataclasses.replace(cfg, robots=tuple(robots))


@pytest.mark.parametrize("variant", ["triangle", "printed observer", "delay-aware observer",
                                     "leader-frame offsets", "pentagon", "paper leader"])
def test_every_run_of_a_batch_is_its_own_model_run(variant: str) -> None:
    """Per-run slip, modes and initial poses reach the right run and robot, on every path of the
    tick (the printed and the delay-aware observers, leader-frame offsets, pinned followers hearing three sources,
    the printed leader law): three runs stepped together give each one's model run, bit for bit."""
    if variant == "printed observer":
        cfg = config("triangle.yaml", mode="paper")
    elif variant == "delay-aware observer":
        cfg = config("triangle.yaml", mode="delay_aware")
    elif variant == "pentagon":
        cfg = config("pentagon.yaml")
    elif variant == "paper leader":
        cfg = config("triangle.yaml")
        paper = dataclasses.replace(cfg.robots[0], leader_mode=LeaderMode.PAPER)
        cfg = dataclasses.replace(cfg, robots=(paper, *cfg.robots[1:]))
    else:
        cfg = config("triangle.yaml")
    if variant == "leader-frame offsets":
        cfg = dataclasses.replace(cfg, robots=tuple(
            dataclasses.replace(r, offset_frame=OffsetFrame.LEADER) for r in cfg.robots))
    assert cfg.robots[0].leader_gains is not None  # the leader first in the config, as in the batch
    base = runs_of(cfg, 3)
    rng = np.random.default_rng(4)
    slip = rng.uniform(1.0, 2.0, base.slip.shape)
    adaptive = rng.uniform(size=base.adaptive.shape) < 0.6
    adaptive[1] = False
    pose = base.initial_pose + rng.normal(0.0, 0.1, base.initial_pose.shape)
    runs = runs_of(cfg, 3, slip=slip, adaptive=adaptive, initial_pose=pose)
    batch = simulate_batch(runs, 3.0, record=True)
    for b in range(3):
        model = simulate_swarm(_run_of(cfg, slip[b], adaptive[b], pose[b]), 3.0)
        assert_run_equal(batch.recorded, b, model, atol=0.0)
        assert batch.names == model.names
    assert not np.allclose(batch.recorded["pose"][0], batch.recorded["pose"][2])  # the runs differ


def test_the_plant_in_substeps_is_the_same_arc() -> None:
    """``exact_substeps`` cuts each period's arc into ``plant_substep_s`` pieces (the model, as
    the sim with constant slip, takes the one arc): only rounding differs, measured 3.3e-13 on
    the triangle, 2.2e-11 on leader.yaml's 3 m/s leader."""
    for name in ("triangle.yaml", "leader.yaml"):
        cfg = config(name)
        batch = simulate_batch(runs_of(cfg), 10.0, record=True, exact_substeps=True)
        assert_run_equal(batch.recorded, 0, simulate_swarm(cfg, 10.0), atol=1e-10)


def _star(cfg: SwarmConfig) -> SwarmConfig:
    """``cfg`` with every follower hearing the leader only: no follower depends on another."""
    return dataclasses.replace(cfg, edges=tuple(("leader", r.name) for r in cfg.robots[1:]))


def test_robots_of_different_kinds_each_get_their_own_parameters() -> None:
    """A follower whose gains, observer and wheels differ from the others' is stepped apart from
    them: on a star (no follower hears another) it moves as it would among followers like it,
    and the others as they would without it."""
    cfg = _star(config("triangle.yaml"))
    f2 = cfg.robots[2]
    assert f2.name == "f2" and f2.follower_gains and f2.observer_gains
    other = dataclasses.replace(
        f2, follower_gains=dataclasses.replace(f2.follower_gains, k1=0.5 * f2.follower_gains.k1),
        observer_gains=dataclasses.replace(f2.observer_gains, alpha1=2.0 * f2.observer_gains.alpha1),
        geometry=dataclasses.replace(f2.geometry, radius_m=1.2 * f2.geometry.radius_m))
    mixed = dataclasses.replace(cfg, robots=(*cfg.robots[:2], other, *cfg.robots[3:]))
    like_f2 = dataclasses.replace(cfg, robots=(cfg.robots[0], *(
        dataclasses.replace(other, name=r.name, offset=r.offset, initial_pose=r.initial_pose,
                            slip=r.slip) for r in cfg.robots[1:])))
    run, alone, among = (simulate_swarm(c, 3.0) for c in (mixed, cfg, like_f2))
    for key in RECORDED:
        for k in (0, 1, 3):
            np.testing.assert_array_equal(getattr(run, key)[:, k], getattr(alone, key)[:, k], err_msg=key)
        np.testing.assert_array_equal(getattr(run, key)[:, 2], getattr(among, key)[:, 2], err_msg=key)
    assert not np.allclose(run.pose[:, 2], alone.pose[:, 2])  # f2 did move otherwise


def test_a_leader_without_a_reference_stands_and_open_loop_keeps_its_estimate() -> None:
    cfg = config("triangle.yaml")
    standing = simulate_swarm(dataclasses.replace(cfg, reference_profile=None), 2.0)
    np.testing.assert_array_equal(standing.pose[:, 0], np.broadcast_to(standing.pose[0, 0], (101, 3)))
    assert np.all(standing.twist[:, 0] == 0.0) and np.all(np.isnan(standing.lyapunov_v2))
    leader = dataclasses.replace(cfg.robots[0], leader_mode=LeaderMode.OPEN_LOOP,
                                 initial_slip_estimate=1.3)
    run = simulate_swarm(dataclasses.replace(cfg, robots=(leader, *cfg.robots[1:])), 2.0)
    assert np.all(run.slip_estimate[:, 0] == 1.3)
    assert np.all(np.isnan(run.lyapunov_v2))  # no law ran
    assert np.all(np.isfinite(run.estimate[-1, 1:]))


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


def test_per_run_slip_for_a_robot_whose_slip_varies_is_refused() -> None:
    """patches.yaml's followers drive through slip patches: every run takes that field, and a
    per-run slip (or a Monte Carlo perturbation of it) for them is refused in one line."""
    cfg = config("patches.yaml")
    for runs in (runs_of(cfg, 2, slip=1.3), monte_carlo(runs_of(cfg), 2, seed=1)):
        with pytest.raises(BatchError) as refused:
            simulate_batch(runs, 1.0)
        assert "slip varies (a ramp or patches)" in str(refused.value)
        assert "\n" not in str(refused.value)


def test_monte_carlo_is_seeded_and_perturbs_every_copy() -> None:
    runs = runs_of(config("triangle.yaml"), 2)
    a, b = monte_carlo(runs, 4, seed=3), monte_carlo(runs, 4, seed=3)
    np.testing.assert_array_equal(a.initial_pose, b.initial_pose)
    np.testing.assert_array_equal(a.slip, b.slip)
    assert a.runs == 8
    assert len({tuple(p.ravel()) for p in a.initial_pose}) == 8
    c = monte_carlo(runs, 4, seed=4)
    assert not np.array_equal(a.initial_pose, c.initial_pose)
