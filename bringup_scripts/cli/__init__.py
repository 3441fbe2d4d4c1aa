"""The ``swarm`` command line: one module per command (``bringup_scripts/cli/<command>.py``, each
with its ``add_parser`` and its handler), the errors that end a command in one line here.

Each command imports what it runs only when it runs (``swarm --help`` imports no rclpy).
"""
from __future__ import annotations

import argparse
import os
import sys

from bringup_scripts.cli import (
    bench,
    check,
    dds_profile,
    formation,
    golden,
    info,
    record,
    recover,
    replay,
    report,
    run,
    tables,
)
from formation_core.topology import TopologyError

# in the order `swarm --help` lists them
COMMANDS = (run, check, formation, tables, bench, replay, record, recover, golden, dds_profile,
            report, info)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm", description="Slip-adaptive distributed formation control on ROS 2 Jazzy."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from bringup_scripts.bags.files import BagError
    from bringup_scripts.bags.replay import ReplayError
    from bringup_scripts.bringup.formation import FormationError
    from bringup_scripts.bringup.options import RunError, RunOptionError
    from bringup_scripts.report.metrics import ReportError
    from formation_core.batch import BatchError
    from formation_core.swarm_model import ModelError
    from swarm_ros.dds import DdsConfigError

    try:
        return int(args.func(args))
    except (TopologyError, BagError, ReportError, DdsConfigError, ReplayError, BatchError,
            ModelError, RunOptionError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except (RunError, FormationError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `swarm report BAG | head -1`: the reader has what it wanted
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes at exit
        return 0
