"""``swarm bench``: figures that are measured, not asserted (benchmarks print their numbers).

``swarm bench observer``: how the distributed observer's error grows with hops and falls with
rate, printed observer (inputs held over a step) against the delay-aware one, on a chain
leader -> f1 -> ... -> fN following the paper's Part 2 leader, in the numpy reference model (which
the graph reproduces exactly in lockstep).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from bringup_scripts.topology_file import NODE_KINDS
from formation_core.swarm_model import config_from_topology, simulate_swarm
from formation_core.topology import parse_topology
from swarm_ros import params


def chain_topology(hops: int, rate_hz: float) -> Any:
    robots = [{"name": "leader", "role": "leader", "initial_pose": [0.0, 0.0, 0.0],
               "reference": {"initial_pose": [0.0, 0.0, 0.0],
                             "profile": {"type": "triangle", "v_amp": 1.0, "w_amp": 1.0}}}]
    robots += [{"name": f"f{k}", "role": "follower", "initial_pose": [-0.4 * k, 0.0, 0.0],
                "offset": [-0.4 * k, 0.0]} for k in range(1, hops + 1)]
    edges = ["leader -> f1"] + [f"f{k} -> f{k + 1}" for k in range(1, hops)]
    data = {"name": f"chain{hops}", "rate_hz": rate_hz, "defaults": {"slip": {"left": 1.5,
            "right": 1.5}}, "robots": robots, "edges": edges}
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    return parse_topology(data, f"chain{hops}", defaults)


def observer_errors(hops: int, rate_hz: float, delay_aware: bool, duration_s: float = 30.0):
    """RMS after 2 s of (position m, v m/s, omega rad/s) errors per hop."""
    topo = chain_topology(hops, rate_hz)
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    defaults["observer"] = {**defaults["observer"], "delay_aware": delay_aware}
    run = simulate_swarm(config_from_topology(topo, defaults), duration_s)
    late = run.time_s >= 2.0
    truth = np.column_stack([run.pose[:, 0], run.twist[:, 0]])  # x, y, theta, v, omega
    out = []
    for k in range(1, hops + 1):
        e = run.estimate[late, k] - truth[late]
        out.append((float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
                    float(np.sqrt(np.mean(e[:, 3] ** 2))), float(np.sqrt(np.mean(e[:, 4] ** 2)))))
    return out


def observer_study(hops: int = 5, rates: tuple[float, ...] = (50.0, 100.0, 200.0),
                   duration_s: float = 30.0) -> str:
    lines = [f"Observer RMS error after 2 s on a chain of {hops} followers (triangle leader, "
             f"{duration_s:g} s, numpy reference model)", "",
             "| rate | observer | " + " | ".join(f"hop {k}" for k in range(1, hops + 1)) + " |",
             "|---|---|" + "---|" * hops]
    for rate in rates:
        for aware in (False, True):
            errs = observer_errors(hops, rate, aware, duration_s)
            label = "delay-aware" if aware else "printed (held)"
            cells = [f"{p:.4f} m, {v:.4f} m/s, {w:.4f} rad/s" for p, v, w in errs]
            lines.append(f"| {rate:g} Hz | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
