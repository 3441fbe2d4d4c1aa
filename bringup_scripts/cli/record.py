"""``swarm record BAG``: record topics of a running ROS graph until Ctrl-C."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bags.record import record

    count, path = record(Path(args.bag), args.topics or None, args.domain_id, args.sim_time,
                         quiet=args.quiet)
    if not args.quiet:
        print(f"swarm: recorded {count} messages to {path}", file=sys.stderr)
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("record", help="record topics of a running ROS graph until Ctrl-C")
    p.add_argument("bag", help="bag directory to create")
    p.add_argument("--topics", nargs="+", help="only these topics (default: every topic)")
    p.add_argument("--sim-time", action="store_true", help="log times from /clock, not the wall")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=handle)
