"""The ``swarm`` command line: one module per command (``bringup_scripts/cli/<command>.py``, each
with its ``add_parser`` and its handler); here the errors that end a command in one line, and the
exit codes of every command (:data:`EXIT_CODES`, in ``swarm --help``; docs/cli.md).

Each command imports what it runs only when it runs (``swarm --help`` imports no rclpy).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys

from bringup_scripts.cli import (
    bench,
    check,
    dds_profile,
    driver_check,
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
from bringup_scripts.cli.arguments import SwarmParser
from formation_core.topology import TopologyError

# in the order `swarm --help` lists them
COMMANDS = (run, check, driver_check, formation, tables, bench, replay, record, recover, golden,
            dds_profile, report, info)


# One scheme for every command (`swarm --help` says it): what a script may rely on.
OK, FAILED, USAGE, HANG, INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = f"""exit codes (every command):
  {OK}    done
  {FAILED}    failed: a run that could not start or finish, a comparison that differs
  {USAGE}    usage or bad input: an option, a topology file or a bag refused (one line on stderr)
  {HANG}    a run's shutdown hung past its grace (the bag is closed; stacks beside it)
  {INTERRUPTED}  interrupted (Ctrl-C; SIGTERM too for run, replay, bench scale); for swarm record
       that is its normal end: {OK}
--quiet silences progress only: warnings and errors are always said on stderr.
--json prints the figures of a command as one JSON document on stdout (docs/cli.md)."""


def version() -> str:
    from importlib import metadata

    try:
        return metadata.version("slipswarm")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = SwarmParser(
        prog="swarm", description="Slip-adaptive distributed formation control on ROS 2 Jazzy.",
        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"swarm {version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The ``swarm`` command: its exit code (:data:`EXIT_CODES`). A reader of its output that
    closed the pipe (``swarm report BAG | head -1``) has what it wanted: no error, no traceback."""
    try:
        try:
            return _run(argv)
        finally:
            sys.stdout.flush()  # a closed pipe shows here, not when the interpreter exits
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # what is still buffered goes nowhere at exit
        return OK


def _say(line: str) -> None:
    with contextlib.suppress(BrokenPipeError):  # stderr closed too: the exit code still says it
        print(line, file=sys.stderr)


def _error(text: str) -> None:
    _say(f"swarm: error: {text}")


def _run(argv: list[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        from bringup_scripts.bags.files import BagError
        from bringup_scripts.bags.replay import ReplayError
        from bringup_scripts.bringup.formation import FormationError
        from bringup_scripts.bringup.options import RunError, RunInterruptedError, RunOptionError
        from bringup_scripts.report.metrics import ReportError
        from formation_core.batch import BatchError
        from formation_core.scenario import ModelError
        from swarm_ros.dds import DdsConfigError

        try:
            return int(args.func(args))
        except (TopologyError, BagError, ReportError, DdsConfigError, ReplayError, BatchError,
                ModelError, RunOptionError) as exc:
            _error(str(exc))
            return USAGE
        except RunInterruptedError as exc:
            _say(f"swarm: {exc}")
            return INTERRUPTED
        except (RunError, FormationError) as exc:
            _error(str(exc))
            return FAILED
    except KeyboardInterrupt:
        _say("swarm: interrupted")
        return INTERRUPTED
