"""``swarm bench slip-map``: the shared slip map's targets (issue 28, item 6), through the real
graph in lockstep and judged from the bags against ground truth (``patches.yaml`` senses without
noise: its odometry is the truth).

Five runs of ``patches.yaml`` (the triangle across a wet and a sandy patch):

- ``no_map``: its ``slip_map`` section removed (every robot on its own: the "before");
- ``map``: as shipped, the robots sharing maps; its merged map is saved at the end;
- ``saved``: as shipped, every robot starting from ``map``'s saved map;
- ``lie_no_map`` / ``lie_saved``: the wet patch removed from the ground (a map that lies), without
  a map and with ``map``'s saved one.

Figures per run: each follower's worst slot error after 10 s, formation RMSE after 10 s, the
leader's worst tracking error inside the patches, and what the maps cost (messages and bytes on
``/<robot>/slip_map``); with ``--cpu``, the runs go one at a time and the CPU of each is given
(user + system of the run and its processes, on this machine)."""
from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bringup_scripts.bags.reader import read_raw
from bringup_scripts.bench.robustness import variant
from bringup_scripts.testing import SwarmBag, run_swarm
from swarm_ros import dds, topics

LATE_S = 10.0
BASE = "patches.yaml"


def variants() -> dict[str, dict[str, Any]]:
    """The topology data of the runs (the saved map is given to two of them later)."""
    shipped = variant(BASE, "map", {})
    without = {k: v for k, v in shipped.items() if k != "slip_map"}
    no_wet = [p for p in shipped["slip_patches"] if p.get("name") != "wet"]
    return {"no_map": {**without, "name": "no_map"}, "map": shipped,
            "saved": {**shipped, "name": "saved"},
            "lie_no_map": {**without, "name": "lie_no_map", "slip_patches": no_wet},
            "lie_saved": {**shipped, "name": "lie_saved", "slip_patches": no_wet}}


def judge(bag: SwarmBag, patches: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of one bag (module doc)."""
    s = bag.series
    m = bag.metrics
    robots = m["robots"]
    leader = next(r for r in robots if topics.qualified(r, topics.REFERENCE) in s)
    lead = s[topics.qualified(leader, topics.ODOM)]
    worst = {}
    for robot in robots:
        if robot == leader:
            continue
        own = s[topics.qualified(robot, topics.ODOM)]
        offset = s[topics.qualified(robot, topics.FORMATION_OFFSET)]
        t = own[:, 0]
        late = t >= LATE_S
        slot = np.column_stack([np.interp(t, lead[:, 0], lead[:, k]) for k in (1, 2)]) + \
            np.column_stack([np.interp(t, offset[:, 0], offset[:, k]) for k in (1, 2)])
        worst[robot] = float(np.max(np.hypot(*(own[late, 1:3] - slot[late]).T)))
    ref = s[topics.qualified(leader, topics.REFERENCE)]
    t = lead[:, 0]
    gap = np.hypot(lead[:, 1] - np.interp(t, ref[:, 0], ref[:, 1]),
                   lead[:, 2] - np.interp(t, ref[:, 0], ref[:, 2]))
    inside = np.zeros(len(t), dtype=bool)
    for p in patches:
        inside |= ((lead[:, 1] >= p["x"][0]) & (lead[:, 1] <= p["x"][1])
                   & (lead[:, 2] >= p["y"][0]) & (lead[:, 2] <= p["y"][1]))
    inside &= t >= LATE_S
    maps = [r for r in read_raw(bag.bag_dir, [topics.qualified(r, topics.SLIP_MAP) for r in robots])]
    return {"worst_slot_error_after_10s_m": worst,
            "formation_rmse_after_10s_m": m.get("formation_rmse_after_10s_m"),
            "leader_error_in_patches_max_m": float(gap[inside].max()) if inside.any() else None,
            "map_messages": len(maps), "map_bytes": int(sum(len(r.data) for r in maps))}


def table(figures: dict[str, dict[str, Any]], duration: float) -> str:
    lines = [f"Slip map on patches.yaml (lockstep, {duration:g} s, from bags against ground "
             "truth)", "", "| run | worst slot error after 10 s (f1 / f2 / f3) | formation RMSE "
             "after 10 s | leader in the patches, max | map messages | map bytes | CPU |",
             "|---|---|---|---|---|---|---|"]
    for name, f in figures.items():
        slots = " / ".join(f"{100 * v:.2f}" for v in f["worst_slot_error_after_10s_m"].values())
        lead = f["leader_error_in_patches_max_m"]
        cpu = f.get("cpu_s")
        lines.append(f"| {name} | {slots} cm | {f['formation_rmse_after_10s_m']:.4f} m | "
                     + ("-" if lead is None else f"{lead:.4f} m")
                     + f" | {f['map_messages']} | {f['map_bytes']} | "
                     + ("-" if cpu is None else f"{cpu:.1f} s") + " |")
    return "\n".join(lines)


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(args: argparse.Namespace) -> int:
    import concurrent.futures

    domain = args.domain_id if args.domain_id is not None else dds.test_domains(os.getpid())[0]
    tmp = tempfile.TemporaryDirectory()
    out = Path(args.out) if args.out else Path(tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    data = variants()
    paths = {}
    for name, d in data.items():
        paths[name] = out / f"{name}.yaml"
        paths[name].write_text(yaml.safe_dump(d, sort_keys=False))
    saved = out / "map.slip_map.json"
    extra = {"saved": ("--slip-map", str(saved)), "lie_saved": ("--slip-map", str(saved)),
             "map": ("--save-slip-map", str(saved))}
    order = [["no_map", "map"], ["saved", "lie_saved"], ["lie_no_map"]]
    bags: dict[str, SwarmBag] = {}
    cpu: dict[str, float] = {}
    jobs = 1 if args.cpu else args.jobs
    for group in order:
        batches = [group[k:k + jobs] for k in range(0, len(group), jobs)]
        for batch in batches:
            before = _cpu()
            with concurrent.futures.ThreadPoolExecutor(max_workers=len(batch)) as pool:
                futures = {name: pool.submit(run_swarm, paths[name], out, args.duration, name=name,
                                             domain_id=domain + k, extra=extra.get(name, ()))
                           for k, name in enumerate(batch)}
                bags.update({name: f.result() for name, f in futures.items()})
            if args.cpu:
                cpu[batch[0]] = _cpu() - before
    figures = {}
    for name in data:
        figures[name] = judge(bags[name], data[name]["slip_patches"] if name.startswith("lie")
                              else data["map"]["slip_patches"])
        if name in cpu:
            figures[name]["cpu_s"] = cpu[name]
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(table(figures, args.duration))
    if args.out:
        print(f"bags and the saved map ({saved.name}) in {out}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (own DDS domain each)")
    p.add_argument("--cpu", action="store_true",
                   help="one run at a time, and the CPU of each (user + system, this machine)")
    p.add_argument("--out", default=None, help="keep the bags here (default: a temp dir)")
    p.add_argument("--domain-id", type=int, default=None, help="first of the domains used")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
