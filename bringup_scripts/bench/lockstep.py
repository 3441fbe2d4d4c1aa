"""``swarm bench lockstep``: a topology run in lockstep through the full ROS graph, timed.

Issue 6's first target is the triangle's 60 s of simulated time in at most 6 s of wall time.
Each run is ``swarm run TOPOLOGY --lockstep`` in a subprocess of its own DDS domain, exactly as a
user starts it; the benchmark times the whole command (start-up, ticking, drain of the bag and
the report), the time until the command says the run is over (the bag closed and the hosts
stopped, before the report of the bag), what the run says of itself ("X s simulated in Y s wall":
hosts started to bag drained) and the CPU of the command and every process it started
(``RUSAGE_CHILDREN``: the hosts are waited for by the run). Bags go to a temporary directory
unless ``--keep`` names one.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from swarm_ros import convert, dds, realtime
from swarm_ros import profile as profiling

REPO = Path(__file__).resolve().parents[2]
TARGET_S = 6.0  # issue 6: the triangle's 60 s in at most 6 s of wall time
FULL = {"duration": 60.0, "repeats": 3}
SMOKE = {"duration": 2.0, "repeats": 1}
RUN_TIMEOUT_S = 600.0
_SAID = re.compile(r"([\d.]+) s simulated in ([\d.]+) s wall, (\d+) messages")


class BenchError(RuntimeError):
    """A run of the benchmark failed (the message is one line)."""


@dataclass(frozen=True)
class LockstepRun:
    """One timed run. wall_s: the whole command, report included; bag_s: from the command's
    start to its line saying the run is over (the bag closed, the hosts stopped), report not
    included; run_s: what ``swarm run`` reports of itself (hosts started to bag drained);
    cpu_s: user + system time of the command and its processes."""

    topology: str
    simulated_s: float
    wall_s: float
    bag_s: float
    run_s: float
    cpu_s: float
    messages: int
    load: float


def run_once(topology: str, duration_s: float, domain: int, out_dir: Path,
             name: str, realtime_priority: int | None = None,
             profile_dir: Path | None = None, extra: tuple[str, ...] = ()) -> LockstepRun:
    """``swarm run TOPOLOGY --lockstep --duration D`` once (``--realtime P`` if given), timed
    from outside; with ``profile_dir`` its processes profile themselves into it
    (swarm_ros/profile.py)."""
    env = dds.environment(domain)
    if profile_dir is not None:
        profile_dir.mkdir(parents=True, exist_ok=True)
        env[profiling.ENV] = str(profile_dir)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    start = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", topology, "--lockstep",
         "--duration", f"{duration_s:g}", "--out", str(out_dir), "--name", name,
         "--domain-id", str(domain), "--json",
         *([] if realtime_priority is None else ["--realtime", str(realtime_priority)]), *extra],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    stderr: list[str] = []
    said_at: list[float] = []

    def read_stderr() -> None:  # the run's lines as they come: when it says it is over
        assert proc.stderr is not None
        for line in proc.stderr:
            if not said_at and _SAID.search(line):
                said_at.append(time.monotonic())
            stderr.append(line)

    def read_stdout() -> None:  # the report (JSON): read so that the pipe never fills up
        assert proc.stdout is not None
        proc.stdout.read()

    # each pipe has one reader (communicate() would read stderr too, racing this one)
    readers = [threading.Thread(target=f, daemon=True) for f in (read_stderr, read_stdout)]
    for reader in readers:
        reader.start()
    try:
        proc.wait(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise BenchError(f"{topology}: no end within {RUN_TIMEOUT_S:.0f} s") from None
    wall = time.monotonic() - start
    for reader in readers:
        reader.join(5.0)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    text = "".join(stderr)
    said = _SAID.search(text)
    if proc.returncode != 0 or said is None or not said_at:
        lines = [line for line in text.splitlines() if line.strip()]
        raise BenchError(f"{topology}: swarm run exited with code {proc.returncode}"
                         + (f": {lines[-1].strip()}" if lines else ""))
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return LockstepRun(topology, float(said.group(1)), wall, said_at[0] - start,
                       float(said.group(2)), cpu, int(said.group(3)), load)


def table(runs: list[LockstepRun], target_s: float | None) -> str:
    """The runs as a Markdown table, then the best and median times against the target."""
    rows = ["| run | simulated | wall (whole command) | to the bag closed (no report) "
            "| swarm run's own | CPU (all processes) | messages | load (1 min) |",
            "|---|---|---|---|---|---|---|---|"]
    rows += [f"| {k} | {r.simulated_s:.1f} s | {r.wall_s:.2f} s | {r.bag_s:.2f} s | "
             f"{r.run_s:.1f} s | {r.cpu_s:.1f} s | {r.messages} | {r.load:.2f} |"
             for k, r in enumerate(runs, 1)]
    lines = []
    for what, values in (("wall time (whole command)", [r.wall_s for r in runs]),
                         ("to the bag closed", [r.bag_s for r in runs])):
        line = (f"{what}: best {min(values):.2f} s, median {statistics.median(values):.2f} s "
                f"for {runs[0].simulated_s:.0f} s simulated "
                f"({runs[0].simulated_s / min(values):.1f}x real time)")
        if target_s is not None:
            line += f"; target <= {target_s:g} s: {'met' if min(values) <= target_s else 'not met'}"
        lines.append(line)
    return "\n".join([*rows, "", *lines])


def _profile_table(topology: str, run: LockstepRun, directory: Path) -> str:
    from bringup_scripts.bench import profile
    from bringup_scripts.bringup import topology_file

    rate_hz = topology_file.load(topology).rate_hz
    ticks = int(round(run.simulated_s * 1e9 / convert.period_ns(rate_hz))) + 1
    return profile.table(profile.load(directory), ticks, run.messages)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``swarm bench lockstep`` (on the ``swarm bench`` parser)."""
    parser.add_argument("topology", nargs="?", default="triangle.yaml",
                        help="topology file or shipped name (default triangle.yaml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help=f"simulated seconds a run (default {FULL['duration']:g}; smoke "
                             f"{SMOKE['duration']:g})")
    parser.add_argument("--repeats", type=int, default=None, metavar="N",
                        help=f"runs, one after the other (default {FULL['repeats']}; smoke "
                             f"{SMOKE['repeats']})")
    parser.add_argument("--smoke", action="store_true",
                        help="one short run (CI): exit 1 unless it simulated the whole duration "
                             "and recorded messages")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="DDS domain of the runs (default: one derived from the process id)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the bags in this directory")
    parser.add_argument("--json", action="store_true", help="print the runs as JSON")
    parser.add_argument("--profile", action="store_true",
                        help="profile the run (one unless --repeats): where a tick's time goes, "
                             "per message kind, node, barrier and recorder (swarm_ros/profile.py)")
    parser.add_argument("--run-arg", action="append", default=[], metavar="ARG",
                        help="pass ARG on to swarm run (e.g. --run-arg=--publish-unread)")
    realtime.add_argument(parser, "the runs (swarm run --realtime)")


def run(args: argparse.Namespace) -> int:
    """``swarm bench lockstep``: print the table (or JSON); 2 on bad options, 1 on a failed run."""
    base = SMOKE if args.smoke else FULL
    duration = float(args.duration if args.duration is not None else base["duration"])
    repeats = int(args.repeats if args.repeats is not None else
                  1 if args.profile else base["repeats"])
    if not duration > 0.0 or repeats < 1:
        print("swarm: error: --duration must be > 0 and --repeats >= 1", file=sys.stderr)
        return 2
    domain = args.domain_id if args.domain_id is not None else \
        dds.test_domains(os.getpid(), size=1)[0]
    if not 0 <= domain <= dds.MAX_DOMAIN_ID:
        print(f"swarm: error: --domain-id must be in 0..{dds.MAX_DOMAIN_ID}, got {domain}",
              file=sys.stderr)
        return 2
    runs: list[LockstepRun] = []
    profiles: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as scratch:
        out_dir = args.keep if args.keep is not None else Path(scratch)
        stamp = time.strftime("%Y%m%d_%H%M%S")
        for k in range(repeats):
            profile_dir = Path(scratch) / f"profile_{k + 1}" if args.profile else None
            try:
                runs.append(run_once(args.topology, duration, domain, out_dir,
                                     f"bench_lockstep_{stamp}_{k + 1}", args.realtime,
                                     profile_dir, tuple(args.run_arg)))
            except BenchError as exc:
                print(f"swarm: error: {exc}", file=sys.stderr)
                return 1
            print(f"  run {k + 1}/{repeats}: {runs[-1].wall_s:.2f} s wall", file=sys.stderr)
            if profile_dir is not None:
                profiles.append(_profile_table(args.topology, runs[-1], profile_dir))
    is_triangle = Path(args.topology).name == "triangle.yaml" and duration == FULL["duration"]
    if args.json:
        print(json.dumps([asdict(r) for r in runs], indent=2))
    else:
        if args.realtime is not None:
            print(f"swarm run --realtime {args.realtime} (SCHED_FIFO)\n")
        print(table(runs, TARGET_S if is_triangle else None))
        for k, text in enumerate(profiles, 1):
            print(f"\nprofile of run {k}: {text}")
    if args.smoke and not all(abs(r.simulated_s - duration) < 0.05 and r.messages > 0
                              for r in runs):
        return 1
    return 0
