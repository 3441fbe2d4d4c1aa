"""``swarm tables``: the paper's Tables 1 and 2, through the graph or the batch core (``--fast``)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bringup_scripts.cli.arguments import json_text, positive_float, positive_int


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.report import tables

    say = (lambda _: None) if args.quiet else (lambda line: print(line, file=sys.stderr))
    if not args.fast and (args.runs is not None or args.seed is not None or args.engine is not None):
        print("swarm: error: --runs, --seed and --engine need --fast", file=sys.stderr)
        return 2
    if args.fast:
        import time

        from formation_core.batch import BatchError

        start = time.perf_counter()
        try:
            text = tables.fast_tables(args.topology, args.duration, args.runs or 1, args.seed or 0,
                                      Path(args.out), args.engine or "auto")
        except BatchError as exc:
            print(f"swarm: error: {exc}", file=sys.stderr)
            return 2
        print(json_text(json.loads((Path(args.out) / "tables_fast.json").read_text()))
              if args.json else text)
        say(f"computed in {time.perf_counter() - start:.1f} s, written to "
            f"{Path(args.out) / 'tables_fast.md'}")
        return 0
    base = args.domain_id if args.domain_id is not None else tables.default_domain()
    try:
        text = tables.tables(args.topology, Path(args.out), args.duration, args.speed, args.jobs,
                             base, say)
    except RuntimeError as exc:  # a run of the table failed (report/tables.py says which)
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 1
    print(json_text(json.loads((Path(args.out) / "tables.json").read_text())) if args.json
          else text)
    say(f"written to {Path(args.out) / 'tables.md'}")
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("tables", help="regenerate the paper's Tables 1 and 2 through the graph")
    p.add_argument("--topology", default="triangle.yaml")
    p.add_argument("--duration", type=positive_float, default=60.0)
    p.add_argument("--speed", type=float, default=None, help="cap on the lockstep pace, x real time")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (own DDS domain each)")
    p.add_argument("--out", default="runs/tables")
    p.add_argument("--domain-id", type=int, default=None, help="first of 8 consecutive domains")
    p.add_argument("--fast", action="store_true",
                   help="compute the tables with the numpy batch core (no ROS), in seconds")
    p.add_argument("--runs", type=positive_int, default=None, metavar="K",
                   help="with --fast: K Monte Carlo runs per cell (initial poses and slip "
                        "perturbed), mean +- std (default 1: the nominal scenario)")
    p.add_argument("--seed", type=int, default=None,
                   help="with --fast --runs K: the Monte Carlo seed (default 0)")
    p.add_argument("--engine", choices=("auto", "numpy", "compiled"), default=None,
                   help="with --fast: what steps the batch (default auto: the compiled kernel where "
                        "it is built or pays for its build, numpy otherwise; docs/batch.md)")
    p.add_argument("--json", action="store_true",
                   help="print the tables' figures as JSON (what OUT/tables.json or, with --fast, "
                        "OUT/tables_fast.json holds, {\"LEVEL/MODE\": {METRIC: VALUE}}, "
                        "a figure not computed as null)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=handle)
