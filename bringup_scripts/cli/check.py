"""``swarm check TOPOLOGY``: validate a topology file and show who hears whom."""
from __future__ import annotations

import argparse
from typing import Any

from bringup_scripts.cli.arguments import json_text


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import check, topology_file

    topology = topology_file.load(args.topology)
    source = str(topology_file.resolve(args.topology))
    print(json_text(figures(topology, source)) if args.json
          else check.describe(topology, source))
    return 0


def figures(topology: Any, source: str) -> dict[str, Any]:
    """What ``swarm check`` says, as data (``--json``): the graph, each follower's inputs, and
    the eigenvalues of H = L + diag(a_i0) (real parts, ascending; None for a swarm too large to
    solve densely, :func:`bringup_scripts.bringup.check.spectrum`)."""
    import numpy as np

    from bringup_scripts.bringup.check import hops_from_leader, spectrum

    hops = hops_from_leader(topology)
    undirected = topology.is_undirected()
    solved = spectrum(topology) if topology.followers else np.zeros(0)
    eig = [] if solved is None else [float(e) for e in solved]
    leader = topology.leader
    return {
        "file": source, "name": topology.name, "ok": True,
        "duration_s": topology.duration_s, "rate_hz": topology.rate_hz,
        "external": [r.name for r in topology.robots if r.driver.value == "external"],
        "leader": {"name": leader.name, "slip": list(leader.slip), "driver": leader.driver.value,
                   "reference": leader.reference.profile.kind.value if leader.reference else None},
        "followers": [{"name": r.name, "hears": list(topology.in_neighbours(r.name)),
                       "pinned": topology.pinned(r.name), "offset_m": list(r.offset or ()),
                       "hops": hops.get(r.name), "slip": list(r.slip), "driver": r.driver.value}
                      for r in topology.followers],
        "edges": [list(e) for e in topology.edges], "undirected": undirected,
        "formations": ["initial"] + [name for name, _ in topology.formations],
        "eigenvalues_real": eig if solved is not None else None,  # None: too large to solve
        "positive_definite": bool(eig[0] > 0) if undirected and eig else None,
    }


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("check", help="validate a topology file and show who hears whom")
    p.add_argument("topology")
    p.add_argument("--json", action="store_true", help="print it as JSON")
    p.set_defaults(func=handle)
