"""``swarm info BAG``: what a bag holds (its files, duration, messages and topics)."""
from __future__ import annotations

import argparse
from pathlib import Path


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bags import info as bag_info

    info = bag_info.describe(Path(args.bag))
    print(bag_info.to_json(info) if args.json else bag_info.format_text(info))
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("info", help="print what a bag holds: its files, duration, messages and "
                                         "topics (like ros2 bag info)")
    p.add_argument("bag", help="bag directory (metadata.yaml + one or more .mcap files)")
    p.add_argument("--json", action="store_true", help="print it as JSON")
    p.set_defaults(func=handle)
