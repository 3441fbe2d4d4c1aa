"""Topologies whose neighbour lies: every link out of one robot delivers false estimates for a
while (the topology's ``links.edges.<j -> i>.lies``, swarm_ros/links.py). Used by
tests/test_resilience_graph.py and ``swarm bench``-style runs of issue 26.

    python tests/tools/lies.py TOPOLOGY LIAR OUT.yaml --start 10 --duration 1 \
        --x 100 --y -100 --v 50 --omega 40          # the issue's injection
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

# the injection: finite, under the old 1e6 bound, beyond what the leader could do
INJECTION = {"x": 100.0, "y": -100.0, "v": 50.0, "omega": 40.0}


def out_links(edges: list[str], liar: str) -> list[str]:
    """Every 'liar -> i' an edge list gives (both directions of 'a -- b')."""
    out = []
    for edge in edges:
        arrow = "->" if "->" in edge else "--"
        a, b = (part.strip() for part in edge.split(arrow))
        if a == liar:
            out.append(f"{a} -> {b}")
        if arrow == "--" and b == liar:
            out.append(f"{b} -> {a}")
    return out


def lying(topology: Path, liar: str, out: Path, lie: dict[str, Any],
          faulty_neighbours: int | None = None, duration_s: float | None = None) -> Path:
    """``topology`` with every link out of ``liar`` lying as ``lie`` says ({start_s,
    duration_s, x, y, v, omega, shift_m}), written to ``out``."""
    data = yaml.safe_load(topology.read_text())
    data["links"] = {"edges": {e: {"lies": [lie]} for e in out_links(data["edges"], liar)}}
    if faulty_neighbours is not None:
        data.setdefault("observer", {})["faulty_neighbours"] = faulty_neighbours
    if duration_s is not None:
        data["duration_s"] = duration_s
    data["name"] = f"{data['name']}_{liar}_lies"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("topology", type=Path)
    parser.add_argument("liar")
    parser.add_argument("out", type=Path)
    parser.add_argument("--start", type=float, default=10.0)
    parser.add_argument("--duration", type=float, default=1.0)
    for key in ("x", "y", "v", "omega"):
        parser.add_argument(f"--{key}", type=float)
    parser.add_argument("--shift", type=float, nargs=2)
    parser.add_argument("--faulty-neighbours", type=int)
    a = parser.parse_args()
    lie: dict[str, Any] = {"start_s": a.start, "duration_s": a.duration}
    lie.update({k: getattr(a, k) for k in ("x", "y", "v", "omega") if getattr(a, k) is not None})
    if a.shift:
        lie["shift_m"] = list(a.shift)
    print(lying(a.topology, a.liar, a.out, lie, a.faulty_neighbours))


if __name__ == "__main__":
    main()
