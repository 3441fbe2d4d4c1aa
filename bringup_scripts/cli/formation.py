"""``swarm formation SHAPE``: change the formation of a running swarm."""
from __future__ import annotations

import argparse


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import formation, topology_file

    topology = topology_file.load(args.topology)
    offsets = formation.shape_offsets(topology, args.shape)
    results = formation.apply(topology, offsets, args.frame, args.domain_id)
    for name, outcome in results.items():
        dx, dy = offsets[name]
        print(f"{name}: offset ({dx:+.2f}, {dy:+.2f}) m: {outcome}")
    return 0 if all(v == "ok" for v in results.values()) else 1


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("formation", help="change the formation of a running swarm")
    p.add_argument("shape", help="a formation of the topology file, 'initial', or 'line'")
    p.add_argument("--topology", required=True, help="the topology the swarm was started with")
    p.add_argument("--frame", choices=("world", "leader"), default=None,
                   help="also switch the offsets' frame")
    p.add_argument("--domain-id", type=int, default=None)
    p.set_defaults(func=handle)
