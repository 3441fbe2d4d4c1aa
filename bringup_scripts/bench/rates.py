"""The rate table of docs/laws.md: every shipped scenario in the numpy model (the graph's lockstep
timing) at other control rates, the shipped gains unchanged. Prints figures, asserts nothing.

    python -m bringup_scripts.bench.rates [--duration S] [--rates 10,20,25,33,50,100] [TOPOLOGY ...]
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from bringup_scripts.bringup import topology_file
from formation_core.swarm_model import simulate_swarm
from swarm_ros import params

RATES_HZ = (10.0, 20.0, 25.0, 33.0, 50.0, 100.0)


def errors(name: str, rate_hz: float, duration_s: float) -> dict[str, float]:
    """Leader RMSE over the run and pooled formation RMSE after 10 s at ``rate_hz``."""
    defaults = {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}
    topology = dataclasses.replace(topology_file.load(name), rate_hz=rate_hz)
    run = simulate_swarm(params.swarm_config(topology, defaults), duration_s)
    leader = np.hypot(*(run.pose[:, 0, :2] - run.reference_pose[:, :2]).T)
    out = {"leader_rmse_m": float(np.sqrt(np.mean(leader ** 2)))}
    late = run.time_s >= 10.0
    if len(run.names) > 1 and late.any():
        gaps = [np.hypot(*(run.pose[late, 0, :2] + run.offset_world[late, i]
                           - run.pose[late, i, :2]).T) for i in range(1, len(run.names))]
        out["formation_rmse_after_10s_m"] = float(np.sqrt(np.mean(np.square(gaps))))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bringup_scripts.bench.rates")
    parser.add_argument("topologies", nargs="*", default=topology_file.shipped_names())
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds a run")
    parser.add_argument("--rates", default=",".join(f"{r:g}" for r in RATES_HZ))
    args = parser.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    print("| scenario | " + " | ".join(f"{r:g} Hz" for r in rates) + " |")
    print("|---|" + "---|" * len(rates))
    for name in args.topologies:
        cells = []
        for rate in rates:
            e = errors(name, rate, args.duration)
            cells.append(f"{e.get('formation_rmse_after_10s_m', e['leader_rmse_m']):.4f} m")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
