"""``swarm dds-profile``: the Fast DDS profile of one host of a multi-host swarm."""
from __future__ import annotations

import argparse


def handle(args: argparse.Namespace) -> int:
    from swarm_ros import dds

    peers = [a.strip() for a in args.peers.split(",") if a.strip()]
    print(dds.peers_profile(args.interface, peers, shared_memory=not args.no_shared_memory), end="")
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("dds-profile",
                            help="write the Fast DDS profile of one host of a multi-host swarm")
    p.add_argument("--interface", required=True, help="this host's address on the swarm's network")
    p.add_argument("--peers", required=True, help="comma-separated addresses of the other hosts")
    p.add_argument("--no-shared-memory", action="store_true",
                   help="UDP only, also between this host's processes")
    p.set_defaults(func=handle)
