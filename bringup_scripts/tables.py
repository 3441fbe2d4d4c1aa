"""``swarm tables``: the paper's Tables 1 and 2 regenerated through the ROS graph.

For each slip level of SPEC 5 and each of adaptive / fixed (every robot in that mode), the
scenario runs through the real nodes in lockstep (reproducible), is recorded, and both RMSEs are
computed from its bag:
Table 1 the leader's tracking RMSE, Table 2 the pooled formation RMSE of the followers.
"""
from __future__ import annotations

import concurrent.futures
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from bringup_scripts import topology_file
from swarm_ros import dds

# SPEC 5 [reading]: (left, right) slip of every robot
SLIP_LEVELS = {"none": (1.0, 1.0), "mild": (1.15, 1.25), "moderate": (1.35, 1.5),
               "severe": (1.7, 2.0)}
# the paper's numbers: (non-adaptive, adaptive)
PAPER_TRACKING = {"none": (0.12, 0.11), "mild": (0.45, 0.18), "moderate": (0.83, 0.22),
                  "severe": (1.37, 0.30)}
PAPER_FORMATION = {"none": (0.10, 0.09), "mild": (0.38, 0.15), "moderate": (0.72, 0.19),
                   "severe": (1.12, 0.26)}
MODES = ("fixed", "adaptive")


def variant(source: Path, slip: tuple[float, float], mode: str) -> dict[str, Any]:
    """The topology with every robot's slip and controller mode replaced."""
    data = yaml.safe_load(source.read_text())
    data.setdefault("defaults", {})["slip"] = {"left": slip[0], "right": slip[1]}
    for robot in data["robots"]:
        robot.pop("slip", None)
        robot.setdefault("controller", {})["mode"] = mode
    return data


def run_one(source: Path, level: str, mode: str, out_dir: Path, duration: float, speed: float,
            domain_id: int) -> dict[str, Any]:
    name = f"{source.stem}_{level}_{mode}"
    topo_path = out_dir / f"{name}.yaml"
    topo_path.write_text(yaml.safe_dump(variant(source, SLIP_LEVELS[level], mode)))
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
    source = topology_file.resolve(topology)
    topology_file.load(source)  # validate before starting anything
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = [(level, mode) for level in SLIP_LEVELS for mode in MODES]
    results: dict[tuple[str, str], dict[str, Any]] = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(run_one, source, level, mode, out_dir, duration, speed,
                               base_domain + k): (level, mode)
                   for k, (level, mode) in enumerate(cases)}
        for future in concurrent.futures.as_completed(futures):
            level, mode = futures[future]
            results[(level, mode)] = future.result()
            r = results[(level, mode)]
            say(f"  {level:<9} {mode:<9} tracking {r['leader_rmse_m']:.4f} m   formation "
                f"{r.get('formation_rmse_m', float('nan')):.4f} m")
    text = render(results, source.name, duration)
    (out_dir / "tables.md").write_text(text)
    (out_dir / "tables.json").write_text(json.dumps(
        {f"{lv}/{md}": {k: results[(lv, md)].get(k) for k in
                        ("leader_rmse_m", "formation_rmse_m", "formation_rmse_after_10s_m")}
         for lv, md in results}, indent=2))
    return text


def render(results: dict[tuple[str, str], dict[str, Any]], source: str, duration: float) -> str:
    def row(level: str, key: str, paper: dict[str, tuple[float, float]]) -> str:
        fixed, adaptive = (results[(level, m)].get(key) for m in MODES)
        s = SLIP_LEVELS[level]
        return (f"| {level} ({s[0]:g}, {s[1]:g}) | {paper[level][0]:.2f} | {paper[level][1]:.2f} "
                f"| {fixed:.4f} | {adaptive:.4f} |")

    head = ("| slip level (left, right) | paper non-adaptive | paper adaptive | ours fixed "
            "| ours adaptive |\n|---|---|---|---|---|")
    out = [f"Tables 1 and 2 of the paper, regenerated through the ROS graph on {source} "
           f"({duration:g} s per run; RMSE in m, computed from each run's bag).", "",
           "Table 1: leader tracking RMSE", "", head]
    out += [row(level, "leader_rmse_m", PAPER_TRACKING) for level in SLIP_LEVELS]
    out += ["", "Table 2: pooled formation RMSE of the followers", "", head]
    out += [row(level, "formation_rmse_m", PAPER_FORMATION) for level in SLIP_LEVELS]
    out += ["", "Table 2b: pooled formation RMSE after 10 s (transient excluded)", "", head]
    out += [row(level, "formation_rmse_after_10s_m", PAPER_FORMATION) for level in SLIP_LEVELS]
    return "\n".join(out) + "\n"


def default_domain() -> int:
    return int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
