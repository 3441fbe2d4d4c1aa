"""``swarm golden``: compare fresh lockstep runs with ``bags/golden`` (or refresh them)."""
from __future__ import annotations

import argparse
from pathlib import Path


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.report import golden

    if args.refresh:
        for path in golden.refresh(args.domain_id):
            print(f"wrote {path}")
        return 0
    import tempfile

    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name in golden.SCENARIOS:
            fresh = golden.record(name, Path(tmp), args.domain_id)
            diffs = golden.differences(golden.GOLDEN_DIR / name, fresh)
            print(f"{name}: " + ("identical to its golden bag" if not diffs else "; ".join(diffs)))
            failures += bool(diffs)
    return 1 if failures else 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("golden", help="compare fresh lockstep runs with bags/golden (or refresh)")
    p.add_argument("--refresh", action="store_true", help="re-record the golden bags on purpose")
    p.add_argument("--domain-id", type=int, default=None)
    p.set_defaults(func=handle)
