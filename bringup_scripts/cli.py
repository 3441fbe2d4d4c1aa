"""The ``swarm`` command line: ``swarm run``, ``swarm report`` (more subcommands as they land)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_core.topology import TopologyError


def _run(args: argparse.Namespace) -> int:
    from bringup_scripts import report
    from bringup_scripts.run import RunOptions, run

    options = RunOptions(
        duration_s=args.duration, out_dir=Path(args.out), speed=args.speed,
        process_per_node=args.process_per_node, quiet=args.quiet, domain_id=args.domain_id,
        run_name=args.name,
    )
    result = run(args.topology, options)
    if not args.quiet:
        print(f"swarm: {result.sim_time_s:.1f} s simulated in {result.wall_time_s:.1f} s wall, "
              f"{result.messages} messages -> {result.bag_dir}"
              + (" (interrupted)" if result.interrupted else ""), file=sys.stderr)
    metrics = report.compute(result.bag_dir)
    print(report.to_json(metrics) if args.json else report.format_text(metrics))
    return 130 if result.interrupted else 0


def _report(args: argparse.Namespace) -> int:
    from bringup_scripts import report

    metrics = report.compute(Path(args.bag))
    print(report.to_json(metrics) if args.json else report.format_text(metrics))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm", description="Slip-adaptive distributed formation control on ROS 2 Jazzy."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run a topology, record it to an MCAP bag, print its metrics")
    p.add_argument("topology", help="a topology file, or the name of a shipped one (leader.yaml)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: file)")
    p.add_argument("--out", default="runs", help="directory for the run's bag (default: runs)")
    p.add_argument("--name", default=None, help="bag directory name (default: <topology>_<time>)")
    p.add_argument("--speed", type=float, default=1.0, help="clock speed, x real time")
    p.add_argument("--process-per-node", action="store_true", help="one OS process per node")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: env)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_run)

    p = sub.add_parser("report", help="print the metrics of a recorded bag")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from bringup_scripts.bag import BagError
    from bringup_scripts.report import ReportError
    from bringup_scripts.run import RunError
    from swarm_ros.dds import DdsConfigError

    try:
        return int(args.func(args))
    except (TopologyError, BagError, ReportError, DdsConfigError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
