"""``swarm recover BAG``: make a bag whose recorder was killed readable again."""
from __future__ import annotations

import argparse
from pathlib import Path


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bags.recover import recover_bag

    count = recover_bag(Path(args.bag))
    print(f"swarm: {args.bag}: {count} messages readable")
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("recover", help="make a bag whose recorder was killed readable again")
    p.add_argument("bag")
    p.set_defaults(func=handle)
