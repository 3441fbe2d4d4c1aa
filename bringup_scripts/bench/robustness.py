"""Robustness studies beyond the paper, through the real graph in lockstep (figures, not asserts).

``python -m bringup_scripts.bench.robustness links``    formation RMSE vs link loss and delay (triangle)
``python -m bringup_scripts.bench.robustness patches``  adaptive vs fixed across slip patches, and how fast
                                                  the slip estimate re-settles after each change
``python -m bringup_scripts.bench.robustness sensing``  formation RMSE vs pose noise and measurement delay

Each variant is a topology file derived from a shipped one, run with ``swarm run --lockstep``
(own DDS domain each, ``--jobs`` at a time) and judged from its bag.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bringup_scripts.bringup import topology_file
from bringup_scripts.testing import SwarmBag, run_swarm
from swarm_ros import dds, topics

SETTLE_BAND = 0.05  # relative band of the slip estimate around the true slip


def variant(base: str, name: str, changes: dict[str, Any],
            robot_changes: dict[str, Any] | None = None) -> dict[str, Any]:
    data = yaml.safe_load(topology_file.resolve(base).read_text())
    data.update(changes)
    data["name"] = name
    for robot in data["robots"]:
        for key, value in (robot_changes or {}).items():
            robot.setdefault(key, {}).update(value)
    return data


def run_variants(variants: dict[str, dict[str, Any]], duration: float, out: Path, jobs: int,
                 first_domain: int) -> dict[str, SwarmBag]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, data in variants.items():
        paths[name] = out / f"{name}.yaml"
        paths[name].write_text(yaml.safe_dump(data))
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {name: pool.submit(run_swarm, path, out, duration, name=name,
                                     domain_id=first_domain + k)
                   for k, (name, path) in enumerate(paths.items())}
        return {name: f.result() for name, f in futures.items()}


# -- links ---------------------------------------------------------------------------------------

LOSSES = (0.0, 0.1, 0.3, 0.5)
DELAYS = (0.0, 0.1)


def grid_table(title: str, corner: str, rows: tuple[float, ...], columns: tuple[float, ...],
               row_label: Any, column_label: Any, cell: Any) -> str:
    """A markdown table of one study over a grid: ``cell(row, column)`` gives each entry."""
    lines = [title, "", f"| {corner} | " + " | ".join(column_label(c) for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for r in rows:
        lines.append(f"| {row_label(r)} | " + " | ".join(cell(r, c) for c in columns) + " |")
    return "\n".join(lines)


def _ms(d: float) -> str:
    return f"{int(d * 1000)} ms"


def links_study(out: Path, duration: float, jobs: int, domain: int, seed: int = 1) -> str:
    def name(d: float, p: float) -> str:
        return f"loss{int(p * 100)}_delay{int(d * 1000)}"

    variants = {name(d, p): variant("triangle.yaml", name(d, p),
                                    {"links": {"drop": p, "delay_s": d, "seed": seed}} if p or d else {})
                for d in DELAYS for p in LOSSES}
    bags = run_variants(variants, duration, out, jobs, domain)

    def cell(d: float, p: float) -> str:
        m = bags[name(d, p)].metrics
        return f"{m['formation_rmse_m']:.3f} / {m['formation_rmse_after_10s_m']:.3f} m"

    return grid_table(f"Formation RMSE on triangle.yaml ({duration:g} s, lockstep, every link faulty "
                      f"alike; seed {seed}): pooled over the run / after 10 s", "delay \\ loss",
                      DELAYS, LOSSES, _ms, lambda p: f"{int(p * 100)} %", cell)


# -- slip patches --------------------------------------------------------------------------------


def resettling(bag: SwarmBag, robot: str) -> list[tuple[float, float | None]]:
    """For each change of the robot's true slip: (time of the change, seconds until both wheel
    estimates stay within SETTLE_BAND of the new truth until the next change; None: never). The
    estimate of the last step before a change may be the next truth's already (a slip map's
    feed-forward blends it in half a control period ahead of the crossing)."""
    series = bag.series
    true = series[topics.qualified(robot, topics.SLIP_TRUE)]
    est = series[topics.qualified(robot, topics.SLIP_ESTIMATE)]
    jumps = np.flatnonzero(np.any(np.abs(np.diff(true[:, 1:3], axis=0)) > 1e-9, axis=1)) + 1
    bounds = [0, *jumps.tolist(), len(true)]
    out: list[tuple[float, float | None]] = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        t0 = true[a, 0]
        t1 = true[b, 0] if b < len(true) else np.inf
        mu = true[a, 1:3]
        window = (est[:, 0] >= t0) & (est[:, 0] < t1)
        times, values = est[window, 0], est[window, 1:3]
        inside = np.all(np.abs(values - mu) <= SETTLE_BAND * mu, axis=1)
        if b < len(true) and len(inside):  # a slip map's feed-forward meets the next change
            nxt = true[b, 1:3]                # a tick early (half a period ahead): not unsettled
            inside[-1] |= bool(np.all(np.abs(values[-1] - nxt) <= SETTLE_BAND * nxt))
        outside = np.flatnonzero(~inside)
        if len(times) == 0 or (len(outside) and outside[-1] == len(times) - 1):
            out.append((float(t0), None))
        else:
            first = 0 if not len(outside) else outside[-1] + 1
            out.append((float(t0), float(times[first] - t0)))
    return out


def patches_study(out: Path, duration: float, jobs: int, domain: int) -> str:
    variants = {mode: variant("patches.yaml", f"patches_{mode}", {},
                              {"controller": {"mode": mode}}) for mode in ("adaptive", "fixed")}
    bags = run_variants(variants, duration, out, jobs, domain)
    lines = [f"patches.yaml ({duration:g} s, lockstep): the triangle swarm crosses 'wet' (slip 1.2 / "
             "1.9) and 'sand' (2.0 / 1.4) from a base of 1.5 / 1.5", "",
             "| mode | leader RMSE | formation RMSE | after 10 s | max formation error |",
             "|---|---|---|---|---|"]
    for mode, bag in bags.items():
        m = bag.metrics
        worst = max(float(np.max(bag.formation_error(f))) for f in m["followers"])
        lines.append(f"| {mode} | {m['leader_rmse_m']:.4f} m | {m['formation_rmse_m']:.4f} m | "
                     f"{m['formation_rmse_after_10s_m']:.4f} m | {worst:.3f} m |")
    lines += ["", f"Adaptive: time for both wheel estimates to stay within {SETTLE_BAND:.0%} of the "
              "new true slip after each change", "", "| robot | " + "changes at t [s]: settling [s]"
              + " |", "|---|---|"]
    for robot in [bags["adaptive"].leader, *bags["adaptive"].metrics["followers"]]:
        cells = [f"{t0:.1f}: " + ("not settled" if s is None else f"{s:.1f}")
                 for t0, s in resettling(bags["adaptive"], robot)]
        lines.append(f"| {robot} | " + ", ".join(cells) + " |")
    return "\n".join(lines)


# -- sensing -----------------------------------------------------------------------------------

NOISES = (0.0, 0.01)
SENSING_DELAYS = (0.0, 0.1)


def sensing_study(out: Path, duration: float, jobs: int, domain: int) -> str:
    def name(d: float, n: float) -> str:
        return f"noise{int(n * 1000)}mm_delay{int(d * 1000)}ms"

    variants = {name(d, n): variant("triangle.yaml", name(d, n), {}, {"sensing": {
        "pose_noise_m": n, "heading_noise_rad": 2 * n, "delay_s": d, "seed": 1}})
        for d in SENSING_DELAYS for n in NOISES}
    bags = run_variants(variants, duration, out, jobs, domain)

    def cell(d: float, n: float) -> str:
        m = bags[name(d, n)].metrics
        return f"{m['leader_rmse_after_10s_m']:.3f} / {m['formation_rmse_after_10s_m']:.3f} m"

    return grid_table(f"triangle.yaml ({duration:g} s, lockstep) with every robot's pose noisy (std "
                      "sigma in x and y, 2 sigma rad in heading) and late: leader RMSE / formation "
                      "RMSE after 10 s", "delay \\ sigma", SENSING_DELAYS, NOISES, _ms,
                      lambda n: f"{n * 1000:g} mm", cell)


STUDIES = {"links": links_study, "patches": patches_study, "sensing": sensing_study}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bringup_scripts.bench.robustness")
    parser.add_argument("study", choices=sorted(STUDIES))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=None, help="keep the bags here (default: a temp dir)")
    parser.add_argument("--domain-id", type=int, default=None, help="first of the domains used")
    args = parser.parse_args(argv)
    domain = args.domain_id if args.domain_id is not None else dds.test_domains(os.getpid())[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        print(STUDIES[args.study](out, args.duration, args.jobs, domain))
    return 0


if __name__ == "__main__":
    sys.exit(main())
