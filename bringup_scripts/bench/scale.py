"""``swarm bench scale``: the real ROS graph at 50 Hz in real time, for N robots.

For each size N and graph (chain, ring, random sparse), a topology of a leader and N - 1 followers
is generated, written to a YAML file and run with ``swarm run`` in a subprocess (own DDS domain,
robots grouped K per host process) for a given wall time, while this process measures it from
outside:

- a **probe** node (its own rclpy context, SingleThreadedExecutor: the EventsExecutor of this
  rclpy fails with ``SystemError`` on callbacks that take ``MessageInfo``) subscribes to
  ``/clock`` and to the ``odom``, ``slip_estimate`` and ``cmd_vel`` of a few robots, and keeps the
  DDS timestamps of every sample: the writer's ``source_timestamp`` (wall clock when it was
  published) and the reader's ``received_timestamp``. Neither depends on when the probe's Python
  callback runs, so a loaded probe does not bias them;
- a **sampler** thread reads ``/proc`` of the supervisor and its children (the host processes)
  every :data:`~bringup_scripts.bench.probe.SAMPLE_PERIOD_S`: utime + stime and VmRSS.

Figures (see :func:`clock_figures`, :func:`latency_figures`), over the ticking window (first to
last ``/clock`` published):

- **RTF**: simulated time / wall time between the first and the last tick, by their publication
  times (the run's own progress line says the same to two digits);
- **deadline misses**: ticks published more than one period after they were due, a tick being due
  one period after the previous one (a gap over two periods: a control period lost, since the
  clock never bursts to catch up); also by arrival at the probe, in the JSON;
- **CPU per robot**: utime + stime of every process of the run gained over the window / wall time
  of the window / N (100 % = one core); and per robot-tick (ms of CPU per robot per tick), which
  depends much less on how much of the machine the run got;
- **RSS per robot**: the largest sum of VmRSS over the run's processes while the clock ticked / N;
- **odometry-to-command latency**: per probed robot, publication of the ``cmd_vel`` answering an
  odometry minus publication of that odometry (the answer is found by stamp: every controller
  publishes ``slip_estimate`` stamped with the odometry's time right after its command); the first
  simulated second (followers wait for their first estimate) is left out. An answer whose command
  came after the robot's next odometry is **late** (the plant ran a period on the old command).

``uptime``'s load average is recorded with every figure: the machine is shared.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bringup_scripts.bench.costs import PROFILE_FLAG, codec_costs, operation_costs, profile_host
from bringup_scripts.bench.probe import Probe, Sampler, clock_figures, latency_figures, percentile
from swarm_ros import dds, realtime

GRAPHS = ("chain", "ring", "random")
SIZES = (4, 8, 16, 32, 64)
SMOKE_SIZES = (4,)
SMOKE_GRAPHS = ("chain",)
SMOKE_DURATION_S = 3.0
RATE_HZ = 50.0
# this benchmark's DDS domains, one per run in turn: above Linux's ephemeral ports (swarm_ros/dds.py)
DOMAINS = range(215, 231)
MAX_PROCESSES = 16  # host processes at most (the ~32 DDS participants a host's discovery reaches)
SPACING_M = 0.6  # grid of formation slots: distance between neighbouring slots
GRID_COLUMNS = 8
PROBE_ROBOTS = 6  # robots whose odometry and commands the probe hears
WARMUP_S = 1.0  # simulated seconds left out of the latency figures
# wall time from starting `swarm run` to the first tick (it grows with the topic count)
START_TIMEOUT_BASE_S = 120.0
START_TIMEOUT_PER_ROBOT2_S = 0.5
# the run's bound on its hosts coming up (swarm run --ready-timeout, default 30 s) is raised to
# this: 4 processes of 16 robots need longer on a loaded machine
READY_TIMEOUT_BASE_S = 60.0
READY_TIMEOUT_PER_ROBOT_S = 2.0
WALL_SLACK_S = 1.0  # a run still ticking this long after its wall time is interrupted
END_GRACE_S = 180.0  # wall time after the last tick for the run to write its report and exit


class BenchError(RuntimeError):
    """Bad benchmark input or a run that could not be measured; the message is one line."""


# -- topologies -------------------------------------------------------------------------------

def follower_names(n: int) -> list[str]:
    return [f"f{k}" for k in range(1, n)]


def graph_edges(graph: str, n: int, seed: int = 0) -> list[str]:
    """Edges of a leader and ``n - 1`` followers, each with a directed path from the leader.

    - ``chain``: leader -> f1 -> f2 -> ... (``n - 1`` hops to the last);
    - ``ring``: leader -> f1 and an undirected ring f1 -- f2 -- ... -- f(n-1) -- f1;
    - ``random``: a random recursive tree (each follower hears the leader or one follower with a
      lower index, uniformly: every follower is reachable) plus ``max(1, (n - 1) // 4)`` extra
      directed edges between followers; sparse (about 1.25 in-neighbours per follower).
    """
    if graph not in GRAPHS:
        raise BenchError(f"unknown graph {graph!r} (graphs: {', '.join(GRAPHS)})")
    if n < 2:
        raise BenchError(f"a swarm needs a leader and at least one follower: N = {n}")
    f = follower_names(n)
    if graph == "chain":
        return ["leader -> f1"] + [f"{a} -> {b}" for a, b in zip(f, f[1:], strict=False)]
    if graph == "ring":
        ring = [f"{a} -- {b}" for a, b in zip(f, f[1:], strict=False)]
        if len(f) >= 3:
            ring.append(f"{f[-1]} -- {f[0]}")
        return ["leader -> f1", *ring]
    rng = random.Random(seed * 1000 + n)
    pairs = [(rng.choice(["leader", *f[:k]]), f[k]) for k in range(len(f))]
    present = set(pairs)
    extra = max(1, len(f) // 4) if len(f) >= 2 else 0
    tries = 0
    while extra > 0 and tries < 1000:
        tries += 1
        j, i = rng.sample(f, 2)
        if (j, i) not in present:
            present.add((j, i))
            pairs.append((j, i))
            extra -= 1
    return [f"{j} -> {i}" for j, i in pairs]


def slot_offsets(n: int) -> dict[str, tuple[float, float]]:
    """Formation slots of the followers on a grid behind the leader (x < 0), rows of
    :data:`GRID_COLUMNS` centred on the leader's line, :data:`SPACING_M` apart."""
    out = {}
    for k, name in enumerate(follower_names(n)):
        row, col = divmod(k, GRID_COLUMNS)
        columns = min(GRID_COLUMNS, n - 1 - row * GRID_COLUMNS)
        out[name] = (round(-SPACING_M * (row + 1), 6),
                     round(SPACING_M * (col - (columns - 1) / 2), 6))
    return out


def topology_data(graph: str, n: int, seed: int = 0, rate_hz: float = RATE_HZ) -> dict[str, Any]:
    """The topology file (as a dict) of ``graph`` with ``n`` robots: the paper's Part 2 leader
    (triangle reference, slip 1.5) and every follower starting in its slot."""
    offsets = slot_offsets(n)
    robots: list[dict[str, Any]] = [{
        "name": "leader", "role": "leader", "initial_pose": [0.0, 0.0, 0.0],
        "reference": {"initial_pose": [0.0, 0.0, 0.0],
                      "profile": {"type": "triangle", "v_amp": 1.0, "w_amp": 1.0}}}]
    robots += [{"name": name, "role": "follower", "initial_pose": [dx, dy, 0.0],
                "offset": [dx, dy]} for name, (dx, dy) in offsets.items()]
    return {"name": f"{graph}{n}", "duration_s": 20, "rate_hz": rate_hz,
            "defaults": {"slip": {"left": 1.5, "right": 1.5}},
            "robots": robots, "edges": graph_edges(graph, n, seed)}


def write_topology(graph: str, n: int, directory: Path, seed: int = 0) -> Path:
    path = Path(directory) / f"{graph}{n}.yaml"
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when PyYAML has it
    path.write_text(yaml.dump(topology_data(graph, n, seed), Dumper=dumper, sort_keys=False))
    return path


def auto_processes(realtime: bool = False) -> int:
    """Host processes of a run when K is automatic: two per CPU, at most :data:`MAX_PROCESSES`.
    More processes than that cost memory (about 35 MB each before any node), start-up time
    (16 processes importing rclpy at once need more than the run's 30 s to be ready on a loaded
    2-CPU machine) and DDS discovery traffic, and cannot run more at once. Under SCHED_FIFO
    (``realtime``) one per CPU: a process runs its turn to the end there, so more would only
    queue (64 robots, ring: RTF 0.994 with 2 processes, 0.925 with 4; BENCHMARKS.md)."""
    per_cpu = 1 if realtime else 2
    return max(1, min(MAX_PROCESSES, per_cpu * (os.cpu_count() or 1)))


def auto_robots_per_process(n: int, processes: int | None = None, realtime: bool = False) -> int:
    """The smallest K that keeps the host processes at most ``processes`` (default
    :func:`auto_processes`)."""
    return max(1, math.ceil(n / (processes or auto_processes(realtime))))


def probed_robots(n: int, count: int = PROBE_ROBOTS) -> list[str]:
    """The leader and followers spread evenly over the indices (the last one included)."""
    names = ["leader", *follower_names(n)]
    if count >= n:
        return names
    picks = sorted({round(k * (n - 1) / (count - 1)) for k in range(count)})
    return [names[k] for k in picks]


# -- one case, measured -----------------------------------------------------------------------

@dataclass
class CaseResult:
    graph: str
    robots: int
    robots_per_process: int
    host_processes: int
    executor: str
    duration_s: float
    domain: int
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    rtf: float = math.nan
    miss_pct: float = math.nan
    max_gap_ms: float = math.nan
    miss_pct_arrival: float = math.nan  # misses by the ticks' arrival at the probe
    ticks: float = math.nan
    cpu_pct_per_robot: float = math.nan
    cpu_pct_supervisor: float = math.nan  # the clock, the recorder, the run's own bookkeeping
    rss_mb_per_robot: float = math.nan
    rss_mb_supervisor: float = math.nan
    latency_p50_ms: float = math.nan
    latency_p99_ms: float = math.nan
    latency_max_ms: float = math.nan
    answered: int = 0
    late: int = 0  # answered after the robot's next odometry: a control period missed
    unanswered: int = 0
    probed: list[str] = field(default_factory=list)
    progress_rtf: float = math.nan  # the run's own last progress line
    formation_rmse_m: float = math.nan
    cpu_ms_per_robot_tick: float = math.nan  # CPU time per robot per tick: load-independent
    leader_rmse_m: float = math.nan
    startup_s: float = math.nan  # wall time from starting `swarm run` to its first tick
    lockstep: bool = False  # run in lockstep: as fast as the graph answers, every tick complete
    intra_process: bool = True  # a host's nodes hear each other in-process (swarm_ros/local_links)
    tap: bool = True  # hosts hand their messages to the recorder through pipes (swarm_ros/tap)
    interrupted: bool = False  # slower than real time: ended after the wall time, by SIGINT
    realtime: int = 0  # SCHED_FIFO priority of every process of the run (0: the default scheduler)
    error: str = ""


def case_name(graph: str, n: int, k: int, executor: str) -> str:
    return f"{graph}{n}_k{k}_{executor}"


def run_case(graph: str, n: int, executor: str, duration_s: float, domain: int,
             robots_per_process: int, work_dir: Path, seed: int = 0,
             say: Any = None, stock_startup: bool = False,
             lockstep: bool = False, intra_process: bool = True, tap: bool = True,
             publish_unread: bool = False) -> CaseResult:
    """Run one topology through ``swarm run`` and measure it (see the module doc)."""
    k = robots_per_process or auto_robots_per_process(n)
    path = write_topology(graph, n, work_dir, seed)
    result = CaseResult(graph, n, k, math.ceil(n / k), executor, duration_s, domain,
                        os.getloadavg(), lockstep=lockstep, intra_process=intra_process, tap=tap)
    probed = probed_robots(n)
    result.probed = probed
    probe = Probe(domain, probed)
    name = case_name(graph, n, k, executor)
    ready_s = READY_TIMEOUT_BASE_S + READY_TIMEOUT_PER_ROBOT_S * n
    cmd = [sys.executable, "-m", "bringup_scripts.cli", "run", str(path),
           *([] if stock_startup else ["--ready-timeout", f"{ready_s:g}"]),
           "--duration", f"{duration_s:g}", "--robots-per-process", str(k), "--executor", executor,
           "--out", str(work_dir), "--name", name, "--domain-id", str(domain), "--json",
           *(["--lockstep"] if lockstep else []),
           *([] if intra_process else ["--no-intra-process"]),
           *([] if tap else ["--record-over-dds"]),
           *(["--publish-unread"] if publish_unread else [])]
    log_path = work_dir / f"{name}.stderr"
    with log_path.open("w") as log:
        launched_ns = time.time_ns()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True,
                                env=dds.environment(domain), cwd=Path(__file__).resolve().parents[2])
        sampler = Sampler(proc.pid)
        try:
            stdout, interrupted = _wait_run(proc, probe, duration_s, start_timeout_s(n))
        finally:
            sampler.close()
            probe.close()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    result.load_after = os.getloadavg()
    stderr = log_path.read_text(errors="replace")
    result.interrupted = interrupted
    if proc.returncode != 0 and not (interrupted and proc.returncode == 130):
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.lstrip().startswith(("swarm: error", "error:"))
                  or "Error" in ln.split(":")[0]]
        result.error = (f"exit code {proc.returncode}: "
                        + (errors or lines or ["no output"])[-1].strip())
        return result
    if probe.clock_publishers > 1:
        result.error = (f"{probe.clock_publishers} /clock publishers in domain {domain}: another "
                        "run shares it; figures discarded")
        return result
    clock = clock_figures([(s, p) for s, p, _ in probe.ticks], RATE_HZ)
    result.rtf, result.miss_pct, result.max_gap_ms, result.ticks = (
        clock["rtf"], clock["miss_pct"], clock["max_gap_ms"], clock["ticks"])
    result.miss_pct_arrival = clock_figures([(s, a) for s, _, a in probe.ticks], RATE_HZ)["miss_pct"]
    arrivals = [p for s, p, _ in probe.ticks if s > 0]
    if len(arrivals) < 2:
        result.error = f"the probe heard {len(arrivals)} ticks of /clock"
        return result
    start_ns, end_ns = min(arrivals), max(arrivals)
    result.startup_s = (start_ns - launched_ns) / 1e9
    for key, value in sampler.figures(start_ns, end_ns, n).items():
        if key != "processes":
            setattr(result, key, value)
    since = start_ns + int(WARMUP_S * 1e9 / max(clock["rtf"], 1e-3))
    latencies: list[float] = []
    for r in probed:
        got = latency_figures(probe.odom[r], probe.answers[r], probe.cmd[r], since, end_ns)
        latencies += got.latencies_ms
        result.answered += got.answered
        result.late += got.late
        result.unanswered += got.unanswered
    result.latency_p50_ms = percentile(latencies, 50)
    result.latency_p99_ms = percentile(latencies, 99)
    result.latency_max_ms = max(latencies) if latencies else math.nan
    rtfs = re.findall(r"real-time factor\s+([0-9.]+)", stderr)
    if rtfs:
        result.progress_rtf = float(rtfs[-1])
    with contextlib.suppress(ValueError, TypeError):
        report = json.loads(stdout)
        result.formation_rmse_m = float(report.get("formation_rmse_m", math.nan))
        result.leader_rmse_m = float(report.get("leader_rmse_m", math.nan))
    if math.isfinite(result.cpu_pct_per_robot) and clock["wall_s"] > 0:
        ticks_per_s = clock["ticks"] / clock["wall_s"]
        result.cpu_ms_per_robot_tick = 10.0 * result.cpu_pct_per_robot / ticks_per_s
    if say is not None:
        say(f"  {graph} N={n} K={k} {executor}: RTF {result.rtf:.3f}, misses "
            f"{result.miss_pct:.1f} %, latency p50 {result.latency_p50_ms:.2f} ms "
            f"p99 {result.latency_p99_ms:.2f} ms, RSS {result.rss_mb_per_robot:.1f} MB/robot")
    return result


def start_timeout_s(n: int) -> float:
    return START_TIMEOUT_BASE_S + START_TIMEOUT_PER_ROBOT2_S * n * n


def _wait_run(proc: subprocess.Popen, probe: Probe, duration_s: float,
              start_timeout: float) -> tuple[str, bool]:
    """Wait (bounded) for the run to tick for ``duration_s`` of wall time, then for it to exit.

    The run is given ``duration_s`` of simulated time: at a real-time factor of 1 it ends on its
    own; a slower one is ended by SIGINT (``swarm run`` then stops the clock, drains, closes the
    bag and reports) once ``duration_s`` of wall time has passed since the first tick. Returns
    the run's stdout (the report's JSON) and whether it was interrupted."""
    started = time.monotonic()
    while not probe.ticks:
        if proc.poll() is not None:
            return proc.communicate()[0], False
        if time.monotonic() - started > start_timeout:
            proc.terminate()
            raise BenchError(f"no /clock within {start_timeout:.0f} s of starting the run")
        time.sleep(0.05)
    ticking = time.monotonic()
    interrupted = False
    while proc.poll() is None and time.monotonic() - ticking < duration_s + WALL_SLACK_S:
        time.sleep(0.05)
    last_ns = int(round(duration_s * 1e9))
    if proc.poll() is None and not (probe.ticks and probe.ticks[-1][0] >= last_ns):
        # still short of its last tick: a slow run; one that has ticked it is ending on its
        # own (drain, report), and a SIGINT then would only cut its exit short
        proc.send_signal(signal.SIGINT)
        interrupted = True
    try:
        stdout, _ = proc.communicate(timeout=END_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.terminate()
        raise BenchError(f"the run did not end within {END_GRACE_S:.0f} s of its last tick") from None
    return stdout, interrupted


# -- output -----------------------------------------------------------------------------------

def _fmt(value: float, digits: int) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(results: list[CaseResult]) -> str:
    lines = ["| graph | N | K (host procs) | executor | RTF | deadline misses | CPU / robot | "
             "CPU / robot-tick | RSS / robot | latency p50 | latency p99 | late answers | "
             "formation RMSE | first tick after | load (1 min) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        head = (f"| {r.graph} | {r.robots} | {r.robots_per_process} ({r.host_processes}) | "
                f"{r.executor}{' (lockstep)' if r.lockstep else ''}"
                f"{'' if r.intra_process else ', DDS links'}"
                f"{'' if r.tap else ', recorder on DDS'}"
                f"{f', FIFO {r.realtime}' if r.realtime else ''} |")
        if r.error:
            lines.append(f"{head} failed: {r.error} |" + " |" * 10
                         + f" {r.load_before[0]:.2f} |")
            continue
        share = r.late / max(r.answered, 1)
        lines.append(
            f"{head} {_fmt(r.rtf, 3)} | {_fmt(r.miss_pct, 1)} % | "
            f"{_fmt(r.cpu_pct_per_robot, 1)} % | {_fmt(r.cpu_ms_per_robot_tick, 2)} ms | "
            f"{_fmt(r.rss_mb_per_robot, 1)} MB | "
            f"{_fmt(r.latency_p50_ms, 2)} ms | {_fmt(r.latency_p99_ms, 2)} ms | "
            f"{_fmt(100 * share, 1)} % | {_fmt(r.formation_rmse_m, 3)} m | "
            f"{_fmt(r.startup_s, 0)} s | {r.load_before[0]:.2f} -> {r.load_after[0]:.2f} |")
    return "\n".join(lines)


def to_json(results: list[CaseResult]) -> str:
    def clean(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    rows = [{k: clean(v) for k, v in asdict(r).items()} for r in results]
    return json.dumps({"rate_hz": RATE_HZ, "cpus": os.cpu_count(), "results": rows}, indent=2)


def from_json(text: str) -> list[CaseResult]:
    """Results written by :func:`to_json` (``--save``), for printing them again."""
    try:
        rows = json.loads(text)["results"]
        out = []
        for row in rows:
            values: dict[str, Any] = {k: (math.nan if v is None else v) for k, v in row.items()}
            for key in ("load_before", "load_after"):
                values[key] = tuple(math.nan if v is None else float(v) for v in values[key])
            values.setdefault("intra_process", False)  # saved before in-process links existed
            values.setdefault("tap", False)  # saved before the hosts' taps existed
            out.append(CaseResult(**values))
        return out
    except (ValueError, KeyError, TypeError) as exc:
        raise BenchError(f"not a results file of swarm bench scale: {exc}") from None


# -- command line -----------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), metavar="N",
                        help="robots per swarm, the leader included (default 4 8 16 32 64)")
    parser.add_argument("--graphs", nargs="+", default=list(GRAPHS), choices=GRAPHS,
                        help="communication graphs (default: all)")
    parser.add_argument("--executors", nargs="+", default=["events"], choices=("events", "single"),
                        help="rclpy executor of the run's processes; several: one run each")
    parser.add_argument("--duration", type=float, default=20.0,
                        help="simulated seconds per run, at real-time pace (default 20)")
    parser.add_argument("--robots-per-process", type=int, nargs="+", default=[0], metavar="K",
                        help=f"robots per host process; several: one run each (default 0: the "
                             f"smallest K with at most {auto_processes()} processes, two per CPU; "
                             f"with --realtime {auto_processes(True)}, one per CPU)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random graphs")
    parser.add_argument("--domain-id", type=int, default=None,
                        help=f"one DDS domain for every run (default: {DOMAINS[0]}-{DOMAINS[-1]} "
                             "in turn)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep topologies, bags and logs in DIR (default: a tmp dir, removed)")
    parser.add_argument("--smoke", action="store_true",
                        help=f"CI smoke: N = {SMOKE_SIZES[0]}, {', '.join(SMOKE_GRAPHS)}, "
                             f"{SMOKE_DURATION_S:g} s")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--save", default=None, metavar="FILE",
                        help="also write the results as JSON to FILE, after every run")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--no-intra-process", action="store_true",
                        help="keep a robot's links between its own nodes on DDS (swarm run "
                             "--no-intra-process), for comparison")
    parser.add_argument("--record-over-dds", action="store_true",
                        help="the recorder subscribes over DDS (swarm run --record-over-dds) "
                             "instead of hearing the hosts through pipes, for comparison")
    parser.add_argument("--publish-unread", action="store_true",
                        help="the hosts write every message to DDS, also those no DDS reader "
                             "reads (swarm run --publish-unread), for comparison")
    parser.add_argument("--lockstep", action="store_true",
                        help="run the swarms in lockstep (as fast as every robot answers each "
                             "tick): the RTF is then the lockstep speed, and the CPU per "
                             "robot-tick the cost of complete ticks (in real time an overloaded "
                             "follower skips stale odometry); misses and latency mean little")
    parser.add_argument("--stock-startup", action="store_true",
                        help="start the runs exactly as `swarm run` does: without it, their "
                             f"hosts get {READY_TIMEOUT_BASE_S:g} s + {READY_TIMEOUT_PER_ROBOT_S:g} "
                             "s per robot to come up (--ready-timeout); the ticking run is the "
                             "same either way")
    realtime.add_argument(parser, "this benchmark and every process of its runs")
    parser.add_argument("--costs", action="store_true",
                        help="print the CPU time of the pieces of a robot-tick (build, "
                             "serialize, publish, deserialize a message; a plant step); run "
                             "nothing else")
    parser.add_argument("--codec", action="store_true",
                        help="print the time per call of each raw CDR codec function "
                             "(swarm_ros/cdr.py) and of the rclpy path it replaces; run nothing "
                             "else")
    parser.add_argument("--show", default=None, metavar="FILE",
                        help="print the results saved in FILE (--save) as a table; run nothing")


def run(args: argparse.Namespace) -> int:
    if args.show:
        try:
            shown = from_json(Path(args.show).read_text())
        except (OSError, BenchError) as exc:
            print(f"swarm: error: {args.show}: {exc}", file=sys.stderr)
            return 2
        print(to_json(shown) if args.json else markdown_table(shown))
        return 0
    if args.costs:
        dds.configure(args.domain_id if args.domain_id is not None else DOMAINS[0])
        print(f"CPU time per operation (this thread, load {os.getloadavg()[0]:.2f})\n")
        print("| operation | CPU |\n|---|---|")
        for label, us in operation_costs():
            print(f"| {label} | {us:.1f} us |")
        return 0
    if args.codec:
        for name, (ours, theirs) in codec_costs().items():
            print(f"{name:24s} {ours:6.2f} us   rclpy path {theirs:6.2f} us   x{theirs / ours:.0f}")
        return 0
    sizes, graphs, duration = args.sizes, args.graphs, args.duration
    if args.smoke:
        sizes, graphs, duration = list(SMOKE_SIZES), list(SMOKE_GRAPHS), SMOKE_DURATION_S
    problems = [f"--sizes: N must be >= 2, got {n}" for n in sizes if n < 2]
    if not duration > 0 or not math.isfinite(duration):
        problems.append(f"--duration must be > 0, got {duration}")
    problems += [f"--robots-per-process must be >= 1 (0: automatic), got {k}"
                 for k in args.robots_per_process if k < 0]
    if args.domain_id is not None and not 0 <= args.domain_id <= dds.MAX_DOMAIN_ID:
        problems.append(f"--domain-id must be in 0..{dds.MAX_DOMAIN_ID}, got {args.domain_id}")
    if problems:
        print(f"swarm: error: {problems[0]}", file=sys.stderr)
        return 2
    say = (lambda _: None) if args.quiet else (lambda text: print(text, file=sys.stderr,
                                                                   flush=True))
    if not realtime.enter_or_say(args.realtime):  # before the probe's threads and the runs
        return 2
    dds.configure(args.domain_id)

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)  # the runs are stopped in `finally`
    interrupted = False
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    results: list[CaseResult] = []
    try:
        cases = [(n, g, k, e) for n in sizes for g in graphs for k in args.robots_per_process
                 for e in args.executors]
        for index, (n, graph, k_asked, executor) in enumerate(cases):
            k = k_asked or auto_robots_per_process(n, realtime=args.realtime is not None)
            domain = args.domain_id if args.domain_id is not None else \
                DOMAINS[index % len(DOMAINS)]
            say(f"swarm bench scale [{index + 1}/{len(cases)}]: {graph} N={n} K={k}, {executor}, "
                f"{duration:g} s (domain {domain}, load {os.getloadavg()[0]:.2f})")
            try:
                result = run_case(graph, n, executor, duration, domain, k, work, args.seed, say,
                                  args.stock_startup, args.lockstep, not args.no_intra_process,
                                  not args.record_over_dds, args.publish_unread)
            except BenchError as exc:
                result = CaseResult(graph, n, k, math.ceil(n / k), executor, duration, domain,
                                    os.getloadavg(), lockstep=args.lockstep,
                                    intra_process=not args.no_intra_process,
                                    tap=not args.record_over_dds, error=str(exc))
            result.realtime = args.realtime or 0
            if result.error:
                say(f"  failed: {result.error}")
            results.append(result)
            if args.save:
                Path(args.save).write_text(to_json(results) + "\n")
            if not args.keep:
                for bag in work.glob(f"{case_name(graph, n, k, executor)}*"):
                    if bag.is_dir():
                        shutil.rmtree(bag, ignore_errors=True)
    except KeyboardInterrupt:
        interrupted = True
        say("swarm bench scale: interrupted")
    finally:
        signal.signal(signal.SIGTERM, previous)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(to_json(results))
    else:
        scheduling = (f", SCHED_FIFO {args.realtime} (--realtime)" if args.realtime
                      else ", default scheduler")
        print(f"Scale: real ROS graph at {RATE_HZ:g} Hz, real time, {duration:g} s simulated per "
              f"run, {os.cpu_count()} CPUs{scheduling}\n")
        print(markdown_table(results))
    if interrupted:
        return 130
    return 1 if any(r.error for r in results) else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == [PROFILE_FLAG] and len(argv) >= 3:
        dds.configure()
        return profile_host(argv[1], argv[2:])
    parser = argparse.ArgumentParser(prog="swarm bench scale", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
