"""``swarm bench noise``: slip identification and formation under pose noise (issue 24, item 5).

Three scenarios, each through the real graph in lockstep and judged from its bag against the
sim's ground truth and true slip, at pose noise 0, 1, 3 and 10 mm (heading 0, 2, 5, 20 mrad),
declared nowhere (the controllers run with the defaults of a clean source):

- ``rest``: a leader and two followers standing in their slots (reference at rest), slip 1.5,
  every estimate started at 1.5: how far the estimates wander from where they started;
- ``slow``: a slow leader (at most 0.08 m/s) that comes to rest and reverses every 12.6 s, slip
  1.4 / 1.6, estimates started at 1.0;
- ``triangle``: ``triangle.yaml`` itself (slip 1.5, estimates started at 1.0).

The topology files can be written alone (``--write DIR``) and bags recorded elsewhere (another
version of the stack) judged alone (``--judge DIR``), so that two versions are compared on the
same files.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bringup_scripts.bench.robustness import run_variants, variant
from bringup_scripts.testing import SwarmBag
from swarm_ros import dds, topics

LEVELS = ((0.0, 0.0), (0.001, 0.002), (0.003, 0.005), (0.01, 0.02))  # (pose [m], heading [rad])
SCENARIOS = ("rest", "slow", "triangle")
LATE_S = 10.0


def _in_slots(data: dict[str, Any], followers: tuple[str, ...]) -> None:
    """Keep ``followers`` only, each starting in its slot behind the leader."""
    leader = data["robots"][0]
    x0, y0 = leader["initial_pose"]["x"], leader["initial_pose"]["y"]
    kept = [leader]
    for robot in data["robots"][1:]:
        if robot["name"] in followers:
            dx, dy = robot["offset"]
            robot["initial_pose"] = {"x": x0 + dx, "y": y0 + dy, "theta_deg": 0}
            kept.append(robot)
    data["robots"] = kept
    data["edges"] = ["leader -> f1", "f1 -> f2"]
    data.pop("formations", None)


def scenario(kind: str, pose_noise_m: float, heading_noise_rad: float, seed: int = 1
             ) -> tuple[str, dict[str, Any]]:
    """(name, topology data) of one scenario at one noise level."""
    name = f"{kind}_{round(pose_noise_m * 1000)}mm"
    sensing = {"pose_noise_m": pose_noise_m, "heading_noise_rad": heading_noise_rad, "seed": seed}
    if kind == "triangle":
        return name, variant("triangle.yaml", name, {}, {"sensing": sensing})
    data = variant("triangle.yaml", name, {}, {"sensing": sensing})
    _in_slots(data, ("f1", "f2"))
    reference = data["robots"][0]["reference"]
    if kind == "rest":
        reference["profile"] = {"type": "constant", "v_offset": 0.0, "w_offset": 0.0}
        for robot in data["robots"]:
            robot["controller"] = {"initial_slip_estimate": 1.5}
    elif kind == "slow":
        reference["profile"] = {"type": "cosine", "v_amp": 0.08, "v_freq": 0.25, "w_amp": 0.1,
                                "w_freq": 0.2}
        data["defaults"]["slip"] = {"left": 1.4, "right": 1.6}
    else:
        raise ValueError(f"unknown scenario {kind!r}: one of {', '.join(SCENARIOS)}")
    return name, data


def variants(kinds: tuple[str, ...] = SCENARIOS) -> dict[str, dict[str, Any]]:
    return dict(scenario(kind, n, h) for kind in kinds for n, h in LEVELS)


def judge(bag: SwarmBag, started_at: float | None) -> dict[str, Any]:
    """The figures of one bag: the worst slip error after 10 s (relative, any robot and wheel),
    the worst drift from ``started_at`` over the whole run (when given), formation RMSE after 10 s
    against ground truth."""
    series = bag.series
    worst_late, worst_drift = 0.0, 0.0
    robots = [t.split("/")[1] for t in series if t.endswith("/" + topics.SLIP_ESTIMATE)]
    for robot in robots:
        est = series[topics.qualified(robot, topics.SLIP_ESTIMATE)]
        true = series[topics.qualified(robot, topics.SLIP_TRUE)]
        truth = np.column_stack([np.interp(est[:, 0], true[:, 0], true[:, i]) for i in (1, 2)])
        late = est[:, 0] >= LATE_S
        worst_late = max(worst_late, float(np.max(np.abs(est[late, 1:3] / truth[late] - 1.0))))
        if started_at is not None:
            worst_drift = max(worst_drift, float(np.max(np.abs(est[:, 1:3] / started_at - 1.0))))
    m = bag.metrics
    return {"slip_error_after_10s": worst_late,
            "drift_from_start": worst_drift if started_at is not None else None,
            "formation_rmse_after_10s_m": m.get("formation_rmse_after_10s_m")}


def table(figures: dict[str, dict[str, Any]], title: str) -> str:
    lines = [title, "", "| scenario | pose noise | worst slip error after 10 s | drift from start "
             "| formation RMSE after 10 s |", "|---|---|---|---|---|"]
    for name, f in figures.items():
        kind, level = name.rsplit("_", 1)
        drift = "-" if f["drift_from_start"] is None else f"{100 * f['drift_from_start']:.2f} %"
        rmse = f["formation_rmse_after_10s_m"]
        lines.append(f"| {kind} | {level} | {100 * f['slip_error_after_10s']:.2f} % | {drift} | "
                     + ("-" if rmse is None else f"{rmse:.4f} m") + " |")
    return "\n".join(lines)


def _started_at(name: str) -> float | None:
    return 1.5 if name.startswith("rest_") else None


def run(args: argparse.Namespace) -> int:
    kinds = tuple(args.scenarios)
    chosen = variants(kinds)
    if args.write is not None:
        out = Path(args.write)
        out.mkdir(parents=True, exist_ok=True)
        for name, data in chosen.items():
            (out / f"{name}.yaml").write_text(yaml.safe_dump(data))
        print(f"swarm: wrote {len(chosen)} topology files to {out}")
        return 0
    if args.judge is not None:
        bags = {name: SwarmBag(Path(args.judge) / name) for name in chosen
                if (Path(args.judge) / name).is_dir()}
        if not bags:
            print(f"swarm: error: no bag named like {next(iter(chosen))} in {args.judge}",
                  file=sys.stderr)
            return 2
    else:
        domain = args.domain_id if args.domain_id is not None else dds.test_domains(os.getpid())[0]
        tmp = tempfile.TemporaryDirectory()
        out = Path(args.out) if args.out else Path(tmp.name)
        bags = run_variants(chosen, args.duration, out, args.jobs, domain)
    figures = {name: judge(bag, _started_at(name)) for name, bag in bags.items()}
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(table(figures, f"Pose noise, declared nowhere (lockstep, {args.duration:g} s, from "
                             "bags against ground truth and true slip)"))
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (own DDS domain each)")
    p.add_argument("--out", default=None, help="keep the bags here (default: a temp dir)")
    p.add_argument("--domain-id", type=int, default=None, help="first of the domains used")
    p.add_argument("--write", default=None, metavar="DIR",
                   help="only write the topology files to DIR")
    p.add_argument("--judge", default=None, metavar="DIR",
                   help="only judge the bags in DIR (named as the topology files)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
