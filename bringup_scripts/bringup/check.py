"""``swarm check``: validate a topology without running it and show who hears whom."""
from __future__ import annotations

import numpy as np

from formation_core.topology import Topology


def hops_from_leader(topology: Topology) -> dict[str, int]:
    """Length of the shortest directed path from the leader to every robot."""
    hops = {topology.leader.name: 0}
    frontier = [topology.leader.name]
    while frontier:
        nxt = []
        for j in frontier:
            for a, b in topology.edges:
                if a == j and b not in hops:
                    hops[b] = hops[j] + 1
                    nxt.append(b)
        frontier = nxt
    return hops


def describe(topology: Topology, source: str) -> str:
    followers = topology.followers
    kind = "undirected" if topology.is_undirected() else "directed"
    lines = [f"{source}: ok - {topology.name}: 1 leader, {len(followers)} followers, "
             f"{len(topology.edges)} directed edges ({kind} among followers), "
             f"{topology.duration_s:g} s at {topology.rate_hz:g} Hz"]
    leader = topology.leader
    ref = leader.reference
    lines.append(f"  {leader.name} (leader): slip {leader.slip[0]:g}/{leader.slip[1]:g}"
                 + (f", tracks a {ref.profile.kind.value} reference" if ref else ", no reference"))
    hops = hops_from_leader(topology)
    width = max(len(r.name) for r in topology.robots)
    for r in followers:
        heard = list(topology.in_neighbours(r.name))
        if topology.pinned(r.name):
            heard.insert(0, f"{leader.name} (pinned)")
        assert r.offset is not None
        lines.append(f"  {r.name:<{width}} hears {', '.join(heard):<28} offset "
                     f"({r.offset[0]:+.2f}, {r.offset[1]:+.2f}) m  {hops[r.name]} hop(s)  "
                     f"slip {r.slip[0]:g}/{r.slip[1]:g}")
    if topology.formations:
        lines.append("  formations: " + ", ".join(["initial"] + [n for n, _ in topology.formations]))
    h = topology.pinning_matrix()
    eig: np.ndarray
    if topology.is_undirected():
        eig = np.linalg.eigvalsh(h)
        lines.append("  eigenvalues of H = L + diag(a_i0): " + ", ".join(f"{e:.4f}" for e in eig)
                     + ("  (positive definite)" if eig.min() > 0 else "  (NOT positive definite)"))
    else:
        eig = np.linalg.eigvals(h)
        lines.append("  H is not symmetric (directed graph); real parts of its eigenvalues: "
                     + ", ".join(f"{e:.4f}" for e in sorted(eig.real)))
    return "\n".join(lines)
