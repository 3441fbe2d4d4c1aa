"""The ``swarm`` command line: ``swarm run``, ``swarm report`` (more subcommands as they land)."""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from formation_core.topology import TopologyError
from swarm_ros import realtime


def _run(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup.options import RunOptions
    from bringup_scripts.bringup.supervisor import run
    from bringup_scripts.report import metrics as report

    if not realtime.enter_or_say(args.realtime):  # before any thread or process: they inherit it
        return 2
    if args.realtime is not None and not args.quiet:
        print(f"swarm: real-time scheduling, SCHED_FIFO {args.realtime}, for every process of the "
              f"run", file=sys.stderr)

    options = RunOptions(
        duration_s=args.duration, out_dir=Path(args.out),
        speed=args.speed if args.speed is not None else 1.0,
        process_per_node=args.process_per_node,
        robots_per_process=args.robots_per_process, separate_sim=args.separate_sim,
        kills=tuple(args.kill or ()), formations=tuple(args.formations or ()),
        respawn_s=args.respawn, quiet=args.quiet, domain_id=args.domain_id,
        run_name=args.name, lockstep=args.lockstep, speed_given=args.speed is not None,
        executor=args.executor, intra_process=not args.no_intra_process,
        tap=not args.record_over_dds, wait_for_hosts=False, external_clock=args.external_clock,
        robots=set(args.robots.split(",")) if args.robots else None,
        foxglove_port=args.foxglove, peers_timeout_s=args.peers_timeout,
        ready_timeout_s=(RunOptions.ready_timeout_s if args.ready_timeout is None
                         else args.ready_timeout),
    )
    try:
        result = run(args.topology, options)
    finally:
        realtime.leave()  # the report and the exit need no real-time priority
    if not args.quiet:
        print(f"swarm: {result.sim_time_s:.1f} s simulated in {result.wall_time_s:.1f} s wall, "
              f"{result.messages} messages"
              + (f" ({result.tapped} through host taps)" if result.tapped else "")
              + f" -> {result.bag_dir}"
              + (" (interrupted)" if result.interrupted else ""), file=sys.stderr)
    if result.degraded:  # whatever --quiet says: a run that degraded says so at its end
        print(f"swarm: the run degraded {len(result.degraded)} time(s), recorded on /diagnostics "
              f"in the bag: {result.degraded[0].removeprefix('swarm: ')}"
              + (" (and more above)" if len(result.degraded) > 1 else ""), file=sys.stderr)
    try:  # the host processes finish exiting meanwhile
        metrics = report.compute(result.bag_dir)
        print(report.to_json(metrics) if args.json else report.format_text(metrics), flush=True)
    finally:
        # the bag is closed and the report out: a Ctrl-C now (or a benchmark's SIGINT that
        # crossed the run's own end) would only turn a finished run into a failed exit
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        result.finish()
    return 130 if result.interrupted else 0


def _replay(args: argparse.Namespace) -> int:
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


def _record(args: argparse.Namespace) -> int:
    from bringup_scripts.bags.record import record

    count, path = record(Path(args.bag), args.topics or None, args.domain_id, args.sim_time,
                         quiet=args.quiet)
    if not args.quiet:
        print(f"swarm: recorded {count} messages to {path}", file=sys.stderr)
    return 0


def _recover(args: argparse.Namespace) -> int:
    from bringup_scripts.bags.recover import recover_bag

    count = recover_bag(Path(args.bag))
    print(f"swarm: {args.bag}: {count} messages readable")
    return 0


def _golden(args: argparse.Namespace) -> int:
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


def _report(args: argparse.Namespace) -> int:
    from bringup_scripts.report import metrics as report

    metrics = report.compute(Path(args.bag))
    print(report.to_json(metrics) if args.json else report.format_text(metrics))
    if args.plots:
        from bringup_scripts.report import plots

        for path in plots.write_figures(Path(args.bag), Path(args.plots)):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def _info(args: argparse.Namespace) -> int:
    from bringup_scripts.bags import info as bag_info

    info = bag_info.describe(Path(args.bag))
    print(bag_info.to_json(info) if args.json else bag_info.format_text(info))
    return 0


def _check(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import check, topology_file

    topology = topology_file.load(args.topology)
    print(check.describe(topology, str(topology_file.resolve(args.topology))))
    return 0


def _formation(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import formation, topology_file

    topology = topology_file.load(args.topology)
    offsets = formation.shape_offsets(topology, args.shape)
    results = formation.apply(topology, offsets, args.frame, args.domain_id)
    for name, outcome in results.items():
        dx, dy = offsets[name]
        print(f"{name}: offset ({dx:+.2f}, {dy:+.2f}) m: {outcome}")
    return 0 if all(v == "ok" for v in results.values()) else 1


def _tables(args: argparse.Namespace) -> int:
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
        print(text)
        say(f"computed in {time.perf_counter() - start:.1f} s, written to "
            f"{Path(args.out) / 'tables_fast.md'}")
        return 0
    base = args.domain_id if args.domain_id is not None else tables.default_domain()
    text = tables.tables(args.topology, Path(args.out), args.duration, args.speed, args.jobs,
                         base, say)
    print(text)
    print(f"written to {Path(args.out) / 'tables.md'}", file=sys.stderr)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from bringup_scripts.bench import model as bench

    if args.what == "observer":
        duration = 30.0 if args.duration is None else args.duration
        print(bench.observer_study(args.hops, tuple(args.rates), duration))
        return 0
    if not bench.is_single_threaded():  # thread pools are sized at import: measure in a fresh process
        import subprocess

        flags = ["--smoke"] if args.smoke else []
        for name in ("runs", "duration", "cpu", "engine"):
            if getattr(args, name) is not None:
                flags += [f"--{name}", str(getattr(args, name))]
        return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "batch", *flags],
                              env=bench.single_threaded_env()).returncode
    sizes = (args.runs,) if args.runs is not None else (
        bench.SMOKE_SIZES if args.smoke else bench.BATCH_SIZES)
    duration = args.duration if args.duration is not None else (0.5 if args.smoke else 10.0)
    engines = bench.ENGINES if args.engine in (None, "both") else (args.engine,)
    try:
        print(bench.batch_bench(sizes, duration, args.cpu, engines=engines))
    except ValueError as exc:  # a CPU this process may not use
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a number > 0")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer >= 1")
    return value


def _at_spec(form: str, example: str) -> Callable[[str], tuple[str, float]]:
    """An argparse type for NAME@T (T a simulated time >= 0 s)."""

    def parse(text: str) -> tuple[str, float]:
        name, sep, at = text.partition("@")
        try:
            value = float(at)
        except ValueError:
            value = math.nan
        if not sep or not name or not math.isfinite(value) or value < 0:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {form}, e.g. {example}")
        return name, value

    return parse


_kill_spec = _at_spec("ROBOT@T", "f2@10")


def _dds_profile(args: argparse.Namespace) -> int:
    from swarm_ros import dds

    peers = [a.strip() for a in args.peers.split(",") if a.strip()]
    print(dds.peers_profile(args.interface, peers, shared_memory=not args.no_shared_memory), end="")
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
    p.add_argument("--speed", type=float, default=None,
                   help="clock speed, x real time (default 1; with --lockstep: as fast as it goes)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the clock only when every robot has answered the last tick: "
                        "reproducible, never falls behind")
    realtime.add_argument(p, "every process and thread of the run, so that no other process's "
                             "time slice cuts a robot's turn of a tick,")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of every process (default: EventsExecutor)")
    p.add_argument("--no-intra-process", action="store_true",
                   help="keep a robot's links between its own nodes on DDS (default: "
                        "in-process, as rclcpp's intra-process communication)")
    p.add_argument("--record-over-dds", action="store_true",
                   help="the recorder subscribes to every topic over DDS (default: each host "
                        "process hands it what it publishes through a pipe, swarm_ros/tap.py; "
                        "always DDS with --kill, --respawn or --robots)")
    p.add_argument("--robots", default=None,
                   help="comma-separated robots to start here (default: all); the others are "
                        "expected from other hosts, drivers or a replay")
    p.add_argument("--external-clock", action="store_true",
                   help="follow a /clock published elsewhere (another bringup, a replay)")
    p.add_argument("--peers-timeout", type=float, default=30.0, metavar="S",
                   help="with --robots and our own clock: wait up to S s for the other robots' "
                        "bringups to announce that they are ready (default 30)")
    p.add_argument("--ready-timeout", type=_positive_float, default=None, metavar="S",
                   help="wall time the robot processes have to come up (default 30)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the run over the Foxglove WebSocket protocol on 127.0.0.1:PORT")
    p.add_argument("--process-per-node", action="store_true", help="one OS process per node")
    p.add_argument("--robots-per-process", type=int, default=0, metavar="K",
                   help="host the robots' nodes in processes of K robots each (default: one "
                        "process for all); 1 = a process per robot, which can fail alone")
    p.add_argument("--separate-sim", action="store_true",
                   help="run the plants (sim_robot) in a process of their own, apart from the "
                        "robots' software")
    p.add_argument("--kill", type=_kill_spec, action="append", metavar="ROBOT@T",
                   help="fault injection: SIGKILL ROBOT's software process at simulated time T "
                        "(implies --separate-sim and a process per robot); repeatable")
    p.add_argument("--formation", type=_at_spec("SHAPE@T", "line@20"), action="append",
                   metavar="SHAPE@T", dest="formations",
                   help="with --lockstep: switch to formation SHAPE (the topology's, 'initial' or "
                        "'line') at simulated time T, as `swarm formation` does; repeatable")
    p.add_argument("--respawn", type=float, default=None, metavar="S",
                   help="restart a robot process that died, S simulated seconds later")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: env)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=_run)

    p = sub.add_parser("check", help="validate a topology file and show who hears whom")
    p.add_argument("topology")
    p.set_defaults(func=_check)

    p = sub.add_parser("formation", help="change the formation of a running swarm")
    p.add_argument("shape", help="a formation of the topology file, 'initial', or 'line'")
    p.add_argument("--topology", required=True, help="the topology the swarm was started with")
    p.add_argument("--frame", choices=("world", "leader"), default=None,
                   help="also switch the offsets' frame")
    p.add_argument("--domain-id", type=int, default=None)
    p.set_defaults(func=_formation)

    p = sub.add_parser("tables", help="regenerate the paper's Tables 1 and 2 through the graph")
    p.add_argument("--topology", default="triangle.yaml")
    p.add_argument("--duration", type=_positive_float, default=60.0)
    p.add_argument("--speed", type=float, default=None, help="cap on the lockstep pace, x real time")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (own DDS domain each)")
    p.add_argument("--out", default="runs/tables")
    p.add_argument("--domain-id", type=int, default=None, help="first of 8 consecutive domains")
    p.add_argument("--fast", action="store_true",
                   help="compute the tables with the numpy batch core (no ROS), in seconds")
    p.add_argument("--runs", type=_positive_int, default=None, metavar="K",
                   help="with --fast: K Monte Carlo runs per cell (initial poses and slip "
                        "perturbed), mean +- std (default 1: the nominal scenario)")
    p.add_argument("--seed", type=int, default=None,
                   help="with --fast --runs K: the Monte Carlo seed (default 0)")
    p.add_argument("--engine", choices=("auto", "numpy", "compiled"), default=None,
                   help="with --fast: what steps the batch (default auto: the compiled kernel where "
                        "it is built or pays for its build, numpy otherwise; docs/batch.md)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_tables)

    p = sub.add_parser("bench", help="print measured figures (observer study, batch core, "
                                     "lockstep speed, scale of the graph, recorder throughput)")
    benches = p.add_subparsers(dest="what", required=True,
                               metavar="{observer,batch,lockstep,scale,recorder}")
    q = benches.add_parser("observer", help="observer error against hops and rates (numpy)")
    q.add_argument("--hops", type=int, default=5)
    q.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 200.0])
    q.add_argument("--duration", type=_positive_float, default=None,
                   help="simulated seconds per run (default 30)")
    q.set_defaults(func=_bench)
    q = benches.add_parser("batch", help="robot-steps/s of the batch core on one core")
    q.add_argument("--duration", type=_positive_float, default=None,
                   help="simulated seconds per run (default 10, --smoke 0.5)")
    q.add_argument("--runs", type=_positive_int, default=None, metavar="B",
                   help="measure this batch size only (default: a few sizes)")
    q.add_argument("--smoke", action="store_true",
                   help="small batches and a short run, to check that it works")
    q.add_argument("--cpu", type=int, default=None,
                   help="the CPU to pin to (default: the first one allowed)")
    q.add_argument("--engine", choices=("numpy", "compiled", "both"), default=None,
                   help="the engine(s) to measure (default both)")
    q.set_defaults(func=_bench)
    from bringup_scripts.bench import lockstep as bench_lockstep
    from bringup_scripts.bench import recorder as bench_recorder
    from bringup_scripts.bench import scale as bench_scale

    q = benches.add_parser("lockstep", help="a topology (the triangle) in lockstep through the "
                                            "full graph: wall time against the 6 s target")
    bench_lockstep.add_arguments(q)
    q.set_defaults(func=bench_lockstep.run)

    q = benches.add_parser("scale", help="N robots through the real graph: RTF, misses, CPU, "
                                         "RSS, latency (BENCHMARKS.md)")
    bench_scale.add_arguments(q)
    q.set_defaults(func=bench_scale.run)
    q = benches.add_parser("recorder", help="sustained messages/s the recorder takes with no drop")
    bench_recorder.add_arguments(q)
    q.set_defaults(func=bench_recorder.run)

    p = sub.add_parser("replay", help="publish a recorded bag again with its timing")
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
    p.set_defaults(func=_replay)

    p = sub.add_parser("record", help="record topics of a running ROS graph until Ctrl-C")
    p.add_argument("bag", help="bag directory to create")
    p.add_argument("--topics", nargs="+", help="only these topics (default: every topic)")
    p.add_argument("--sim-time", action="store_true", help="log times from /clock, not the wall")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_record)

    p = sub.add_parser("recover", help="make a bag whose recorder was killed readable again")
    p.add_argument("bag")
    p.set_defaults(func=_recover)

    p = sub.add_parser("golden", help="compare fresh lockstep runs with bags/golden (or refresh)")
    p.add_argument("--refresh", action="store_true", help="re-record the golden bags on purpose")
    p.add_argument("--domain-id", type=int, default=None)
    p.set_defaults(func=_golden)

    p = sub.add_parser("dds-profile",
                       help="write the Fast DDS profile of one host of a multi-host swarm")
    p.add_argument("--interface", required=True, help="this host's address on the swarm's network")
    p.add_argument("--peers", required=True, help="comma-separated addresses of the other hosts")
    p.add_argument("--no-shared-memory", action="store_true",
                   help="UDP only, also between this host's processes")
    p.set_defaults(func=_dds_profile)

    p = sub.add_parser("report", help="print the metrics of a recorded bag")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--plots", metavar="OUT_DIR", default=None,
                   help="also write the paper-style figures (PNG) and summary.md there")
    p.set_defaults(func=_report)

    p = sub.add_parser("info", help="print what a bag holds: its files, duration, messages and "
                                    "topics (like ros2 bag info)")
    p.add_argument("bag", help="bag directory (metadata.yaml + one or more .mcap files)")
    p.add_argument("--json", action="store_true", help="print it as JSON")
    p.set_defaults(func=_info)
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
