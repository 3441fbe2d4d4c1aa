"""``swarm report BAG``: the metrics of a recorded bag (and, with ``--plots``, its figures; with
``--foxglove-layout``, a Foxglove layout for its robots)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.report import metrics as report

    metrics = report.compute(Path(args.bag))
    print(report.to_json(metrics) if args.json else report.format_text(metrics))
    if args.plots:
        from bringup_scripts.report import plots

        for path in plots.write_figures(Path(args.bag), Path(args.plots)):
            print(f"wrote {path}", file=sys.stderr)
    if args.save_slip_map:
        from bringup_scripts.bringup import slip_maps

        try:
            cells = slip_maps.save_merged(Path(args.bag), args.save_slip_map)
        except (slip_maps.SlipMapError, OSError) as error:
            print(f"swarm: error: --save-slip-map: {error}", file=sys.stderr)
            return 2
        print(f"wrote {args.save_slip_map} (the run's merged slip map, {cells} cells)",
              file=sys.stderr)
    if args.foxglove_layout:
        from bringup_scripts.report import foxglove

        print(f"wrote {foxglove.write_layout(Path(args.bag), Path(args.foxglove_layout))}", file=sys.stderr)
    return 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("report", help="print the metrics of a recorded bag")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plots", metavar="OUT_DIR", default=None,
                   help="also write the paper-style figures (PNG) and summary.md there")
    p.add_argument("--foxglove-layout", metavar="OUT_JSON", default=None,
                   help="also write a Foxglove layout for the bag's robots (3D on /tf, plots)")
    p.add_argument("--save-slip-map", metavar="FILE", default=None,
                   help="also save the run's merged slip map (every robot's last) to FILE")
    p.set_defaults(func=handle)
