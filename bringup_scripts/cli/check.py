"""``swarm check TOPOLOGY``: validate a topology file and show who hears whom."""
from __future__ import annotations

import argparse


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import check, topology_file

    topology = topology_file.load(args.topology)
    print(check.describe(topology, str(topology_file.resolve(args.topology))))
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("check", help="validate a topology file and show who hears whom")
    p.add_argument("topology")
    p.set_defaults(func=handle)
