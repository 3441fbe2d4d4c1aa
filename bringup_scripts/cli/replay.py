"""``swarm replay BAG``: publish a recorded bag again with its timing."""
from __future__ import annotations

import argparse
import sys


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bags.replay import ReplayOptions, parse_remaps, parse_wait_for, replay

    options = ReplayOptions(rate=args.rate, topics=args.topics or (), exclude=args.exclude or (),
                            remap=parse_remaps(args.remap or []), loop=args.loop,
                            clock=args.clock, domain_id=args.domain_id, delay_s=args.delay,
                            min_subscribers=parse_wait_for(args.wait_for or []))
    import signal as _signal
    import threading

    stop = threading.Event()
    for sig in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(sig, lambda *_: stop.set())
    count = replay(args.bag, options, stop)
    if not args.quiet:
        print(f"swarm: replayed {count} messages from {args.bag}", file=sys.stderr)
    return 130 if stop.is_set() else 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("replay", help="publish a recorded bag again with its timing")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed, x recorded")
    p.add_argument("--topics", nargs="+", help="only these topics (names or glob patterns)")
    p.add_argument("--exclude", nargs="+", help="not these topics (names or glob patterns)")
    p.add_argument("--remap", nargs="+", metavar="FROM:=TO", help="publish FROM as TO")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--clock", action="store_true",
                   help="publish a fresh /clock from the playback time (not the recorded one)")
    p.add_argument("--wait-for", nargs="+", metavar="TOPIC=N",
                   help="start only once TOPIC has N subscribers (default: one per topic)")
    p.add_argument("--delay", type=float, default=0.5,
                   help="seconds to wait once every topic has a subscriber (default 0.5)")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=handle)
