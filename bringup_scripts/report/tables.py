"""``swarm tables``: the paper's Tables 1 and 2 regenerated through the ROS graph, like for like.

Table 1 (the leader's tracking RMSE) runs on the paper's Part 1 scenario, the reversing reference
of ``leader.yaml``, and on the Part 2 swarm's leader; Table 2 (the followers' pooled formation
RMSE) on the Part 2 swarm (``triangle.yaml`` by default). For each slip level of SPEC 5 every
variant of :data:`VARIANTS` runs through the real nodes in lockstep (reproducible), is recorded,
and its RMSEs are computed from its bag: the paper's printed law with mu_hat = 1 (its
non-adaptive baseline), the reversible law with mu_hat = 1, the adaptive laws, and the adaptive
laws with the paper's own observer (weight 1 on the leader, inputs held over a step).

``swarm tables --fast`` computes the fixed and adaptive columns with the batch core
(formation_core/batch.py): all slip levels x modes in one batch, no ROS, in seconds; ``--runs K``
adds K Monte Carlo seeds per cell (initial poses and slip perturbed) and gives mean +- std.
"""
from __future__ import annotations

import concurrent.futures
import json
import os
import queue
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from bringup_scripts.bringup import topology_file
from swarm_ros import dds

# SPEC 5 [reading]: (left, right) slip of every robot
SLIP_LEVELS = {"none": (1.0, 1.0), "mild": (1.15, 1.25), "moderate": (1.35, 1.5),
               "severe": (1.7, 2.0)}
# the paper's numbers: (non-adaptive, adaptive)
PAPER_TRACKING = {"none": (0.12, 0.11), "mild": (0.45, 0.18), "moderate": (0.83, 0.22),
                  "severe": (1.37, 0.30)}
PAPER_FORMATION = {"none": (0.10, 0.09), "mild": (0.38, 0.15), "moderate": (0.72, 0.19),
                   "severe": (1.12, 0.26)}
METRIC_KEYS = ("leader_rmse_m", "formation_rmse_m", "formation_rmse_after_10s_m")
MODES = ("fixed", "adaptive")  # the fast tables' modes (the batch core runs these two)

# Like for like (docs/tables.md): the paper's Table 1 is its Part 1 scenario, the reversing
# leader alone (leader.yaml), its Table 2 the Part 2 swarm. Each column is a variant of a run:
# (leader mode, follower mode, observer overrides).
PART1 = "leader.yaml"
VARIANTS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "printed_fixed": ("paper_fixed", "fixed", {}),  # the paper's printed law, mu_hat = 1
    "fixed": ("fixed", "fixed", {}),  # the reversible law, mu_hat = 1
    "adaptive": ("adaptive", "adaptive", {}),
    # the paper's own observer: weight 1 on the leader, inputs held over a step
    "adaptive_paper_observer": ("adaptive", "adaptive", {"leader_weight": 1.0, "mode": "paper"}),
}
PART1_VARIANTS = ("printed_fixed", "fixed", "adaptive")
COLUMNS = {"printed_fixed": "ours printed law, mu_hat = 1", "fixed": "ours reversible, mu_hat = 1",
           "adaptive": "ours adaptive", "adaptive_paper_observer": "ours adaptive, paper's observer"}


def variant(source: Path, slip: tuple[float, float], mode: str, leader_mode: str | None = None,
            observer: dict[str, Any] | None = None) -> dict[str, Any]:
    """The topology with every robot's slip and controller mode replaced (the leader's by
    ``leader_mode`` when given) and the observer's parameters overridden by ``observer``."""
    data = yaml.safe_load(source.read_text())
    data.setdefault("defaults", {})["slip"] = {"left": slip[0], "right": slip[1]}
    for robot in data["robots"]:
        robot.pop("slip", None)
        own = leader_mode if leader_mode is not None and robot.get("role") == "leader" else mode
        robot.setdefault("controller", {})["mode"] = own
    if observer:
        data["observer"] = {**(data.get("observer") or {}), **observer}
    return data


def run_one(source: Path, level: str, name_of: str, out_dir: Path, duration: float, speed: float,
            domain_id: int) -> dict[str, Any]:
    leader_mode, mode, observer = VARIANTS[name_of]
    name = f"{source.stem}_{level}_{name_of}"
    topo_path = out_dir / f"{name}.yaml"
    topo_path.write_text(yaml.safe_dump(variant(source, SLIP_LEVELS[level], mode, leader_mode,
                                                observer)))
    proc = subprocess.run(
        [sys.executable, "-m", "bringup_scripts.cli", "run", str(topo_path), "--duration",
         str(duration), "--lockstep", *(["--speed", str(speed)] if speed else []), "--out",
         str(out_dir), "--name", name, "--json", "--quiet", "--domain-id", str(domain_id)],
        env=dds.environment(domain_id), capture_output=True, text=True,
    )
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or ["no output"]
        raise RuntimeError(f"{name}: {lines[-1]}")
    return json.loads(proc.stdout)


def tables(topology: str, out_dir: Path, duration: float, speed: float, jobs: int,
           base_domain: int, say: Any = print) -> str:
    """Table 1 on the Part 1 scenario and on ``topology``'s leader, Table 2 on ``topology``, each
    variant of :data:`VARIANTS` at every slip level, through the graph in lockstep."""
    source = topology_file.resolve(topology)
    part1 = topology_file.resolve(PART1)
    for path in (source, part1):
        topology_file.load(path)  # validate before starting anything
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = [(part1, level, v) for level in SLIP_LEVELS for v in PART1_VARIANTS]
    cases += [(source, level, v) for level in SLIP_LEVELS for v in VARIANTS]
    domains: queue.Queue[int] = queue.Queue()
    for k in range(max(1, jobs)):
        domains.put(base_domain + k)

    def job(path: Path, level: str, name_of: str) -> dict[str, Any]:
        domain = domains.get()
        try:
            return run_one(path, level, name_of, out_dir, duration, speed, domain)
        finally:
            domains.put(domain)

    results: dict[tuple[str, str, str], dict[str, Any]] = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(job, *case): case for case in cases}
        for future in concurrent.futures.as_completed(futures):
            path, level, name_of = futures[future]
            r = results[(path.name, level, name_of)] = future.result()
            say(f"  {path.stem:<9} {level:<9} {name_of:<24} tracking {r['leader_rmse_m']:.4f} m"
                f"   formation {r.get('formation_rmse_m', float('nan')):.4f} m")
    text = render_like_for_like(results, part1.name, source.name, duration)
    (out_dir / "tables.md").write_text(text)
    (out_dir / "tables.json").write_text(json.dumps(
        {f"{scenario}/{lv}/{v}": {k: r.get(k) for k in METRIC_KEYS}
         for (scenario, lv, v), r in sorted(results.items())}, indent=2))
    return text


def render_like_for_like(results: dict[tuple[str, str, str], dict[str, Any]], part1: str,
                         part2: str, duration: float) -> str:
    """The graph's tables beside the paper's: Table 1 on Part 1 (and Part 2's leader), Table 2
    on Part 2, a column per variant."""
    def table(scenario: str, key: str, paper: dict[str, tuple[float, float]],
              variants: tuple[str, ...]) -> list[str]:
        head = ["| slip level (left, right) | paper non-adaptive | paper adaptive | "
                + " | ".join(COLUMNS[v] for v in variants) + " |",
                "|---|---|---|" + "---|" * len(variants)]
        rows = []
        for level, s in SLIP_LEVELS.items():
            cells = " | ".join(f"{results[(scenario, level, v)].get(key):.4f}" for v in variants)
            rows.append(f"| {level} ({s[0]:g}, {s[1]:g}) | {paper[level][0]:.2f} | "
                        f"{paper[level][1]:.2f} | {cells} |")
        return head + rows

    every = tuple(VARIANTS)
    out = [f"Tables 1 and 2 of the paper, regenerated through the ROS graph in lockstep "
           f"({duration:g} s per run; RMSE in m, computed from each run's bag).", "",
           f"Table 1: leader tracking RMSE, Part 1 ({part1}: the reversing reference, as the "
           "paper's Table 1)", ""]
    out += table(part1, "leader_rmse_m", PAPER_TRACKING, PART1_VARIANTS)
    out += ["", f"Table 1b: leader tracking RMSE, Part 2 ({part2}'s leader: a gentler reference "
            "that never reverses and starts on the leader)", ""]
    out += table(part2, "leader_rmse_m", PAPER_TRACKING, every)
    out += ["", f"Table 2: pooled formation RMSE of the followers ({part2})", ""]
    out += table(part2, "formation_rmse_m", PAPER_FORMATION, every)
    out += ["", "Table 2b: pooled formation RMSE after 10 s (transient excluded)", ""]
    out += table(part2, "formation_rmse_after_10s_m", PAPER_FORMATION, every)
    return "\n".join(out) + "\n"


def render(results: dict[tuple[str, str], dict[str, Any]], source: str, duration: float,
           how: str | None = None, spread: dict[tuple[str, str], dict[str, Any]] | None = None) -> str:
    """The fast tables as markdown; ``spread`` (std per cell) is shown as mean +- std."""
    def cell(level: str, mode: str, key: str) -> str:
        value = f"{results[(level, mode)].get(key):.4f}"
        return value if spread is None else f"{value} ± {spread[(level, mode)].get(key):.4f}"

    def row(level: str, key: str, paper: dict[str, tuple[float, float]]) -> str:
        fixed, adaptive = (cell(level, m, key) for m in MODES)
        s = SLIP_LEVELS[level]
        return (f"| {level} ({s[0]:g}, {s[1]:g}) | {paper[level][0]:.2f} | {paper[level][1]:.2f} "
                f"| {fixed} | {adaptive} |")

    head = ("| slip level (left, right) | paper non-adaptive | paper adaptive | ours fixed "
            "| ours adaptive |\n|---|---|---|---|---|")
    out = [f"Tables 1 and 2 of the paper, {how}. 'fixed' is the reversible law with mu_hat = 1, "
           "not the paper's printed non-adaptive law (`swarm tables` without --fast runs that too, "
           "and Part 1 for Table 1: docs/tables.md).", "",
           "Table 1: leader tracking RMSE", "", head]
    out += [row(level, "leader_rmse_m", PAPER_TRACKING) for level in SLIP_LEVELS]
    out += ["", "Table 2: pooled formation RMSE of the followers", "", head]
    out += [row(level, "formation_rmse_m", PAPER_FORMATION) for level in SLIP_LEVELS]
    out += ["", "Table 2b: pooled formation RMSE after 10 s (transient excluded)", "", head]
    out += [row(level, "formation_rmse_after_10s_m", PAPER_FORMATION) for level in SLIP_LEVELS]
    return "\n".join(out) + "\n"


def default_domain() -> int:
    return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)


# Monte Carlo perturbation of --fast --runs K: initial position and heading noise, relative slip noise
MC_POSE_SIGMA_M = 0.05
MC_HEADING_SIGMA_DEG = 5.0
MC_SLIP_SIGMA = 0.02


def fast_tables(topology: str, duration: float, samples: int = 1, seed: int = 0,
                out_dir: Path | None = None, engine: str = "auto") -> str:
    """The tables from the batch core: every slip level x mode in one batch (``samples`` Monte
    Carlo copies of each, see :func:`formation_core.batch.monte_carlo`, when > 1), stepped by
    ``engine`` (:func:`formation_core.batch.simulate_batch`)."""
    import numpy as np

    from batch_engine import simulate_batch
    from bringup_scripts.report.metrics import LATE_START_S
    from formation_core.batch import monte_carlo, runs_of
    from swarm_ros import params

    source = topology_file.resolve(topology)
    config = params.swarm_config(topology_file.load(source), node_defaults())
    cases = [(level, mode) for level in SLIP_LEVELS for mode in MODES]
    robots = len(config.robots)
    slip = np.array([[SLIP_LEVELS[level]] * robots for level, _ in cases])
    adaptive = np.array([[mode == "adaptive"] * robots for _, mode in cases])
    runs = runs_of(config, len(cases), slip=slip, adaptive=adaptive)
    if samples > 1:
        runs = monte_carlo(runs, samples, seed, MC_POSE_SIGMA_M, float(np.radians(MC_HEADING_SIGMA_DEG)),
                           MC_SLIP_SIGMA)
    result = simulate_batch(runs, duration, late_start_s=LATE_START_S, engine=engine)
    results, spread = {}, {}
    for c, case in enumerate(cases):
        rows = slice(c * samples, (c + 1) * samples)
        values = {key: getattr(result, key)[rows] for key in METRIC_KEYS}
        results[case] = {key: float(np.mean(v)) for key, v in values.items()}
        spread[case] = {key: float(np.std(v)) for key, v in values.items()}
    stepped = ("numpy" if result.engine == "numpy" else
               f"numpy to tick {result.compiled_from_tick}, then its compiled kernel")
    how = (f"computed by the batch core (formation_core/batch.py, {stepped}, no ROS) on {source.name} "
           f"({duration:g} s per run; RMSE in m")
    how += (f"; mean ± std over {samples} Monte Carlo runs per cell, seed {seed}: every robot's "
            f"initial position + N(0, ({MC_POSE_SIGMA_M * 100:g} cm)²) per axis, heading + N(0, "
            f"({MC_HEADING_SIGMA_DEG:g}°)²), slip ratios × (1 + N(0, ({MC_SLIP_SIGMA * 100:g} %)²)))"
            if samples > 1 else ")")
    text = render(results, source.name, duration, how, spread if samples > 1 else None)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "tables_fast.md").write_text(text)
        (out_dir / "tables_fast.json").write_text(json.dumps(
            {f"{lv}/{md}": {**results[(lv, md)], **({f"{k}_std": spread[(lv, md)][k] for k in METRIC_KEYS}
                                                    if samples > 1 else {})}
             for lv, md in cases}, indent=2))
    return text


def node_defaults() -> dict[str, dict[str, Any]]:
    from swarm_ros import params

    return {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}
