"""``swarm bench WHAT``: measured figures (observer study, batch core, lockstep speed, scale of
the graph, recorder throughput); the benchmarks themselves are in :mod:`bringup_scripts.bench`.
Each prints a table, or with ``--json`` one JSON document of the same figures."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from bringup_scripts.cli.arguments import json_text, positive_float, positive_int


def observer(args: argparse.Namespace) -> int:
    from bringup_scripts.bench import model as bench

    duration = 30.0 if args.duration is None else args.duration
    if not args.json:
        print(bench.observer_study(args.hops, tuple(args.rates), duration))
        return 0
    rows = [{"rate_hz": rate, "observer": mode,
             "hops": [{"hop": k, "position_m": p, "v_mps": v, "omega_radps": w}
                      for k, (p, v, w) in enumerate(
                          bench.observer_errors(args.hops, rate, mode, duration), start=1)]}
            for rate in args.rates for mode in bench.OBSERVER_MODES]
    print(json_text({"hops": args.hops, "duration_s": duration, "after_s": 2.0, "rows": rows}))
    return 0


def hops(args: argparse.Namespace) -> int:
    """``swarm bench hops``: the last follower's observer error against hops, for each mode."""
    from bringup_scripts.bench import model as bench

    if args.graphs:
        duration = 20.0 if args.duration is None else args.duration
        found = [bench.graph_errors(g, args.robots, m, duration)
                 for g in args.graphs for m in args.modes]
        print(json_text({"duration_s": duration, "rows": found}) if args.json
              else bench.graphs_table(found, duration))
        return 0
    args.duration = 30.0 if args.duration is None else args.duration
    rows = bench.hop_errors(tuple(args.hops), args.rate, args.duration, tuple(args.modes))
    if args.json:
        print(json_text({"rate_hz": args.rate, "duration_s": args.duration, "after_s": 2.0,
                         "rows": rows}))
    else:
        print(bench.hops_table(rows, args.rate, args.duration))
    return 0


def batch(args: argparse.Namespace) -> int:
    from bringup_scripts.bench import model as bench

    if not bench.is_single_threaded():  # thread pools are sized at import: measure in a fresh process
        import subprocess

        flags = ["--smoke"] if args.smoke else []
        flags += ["--json"] if args.json else []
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
        print(json_text(batch_figures(sizes, duration, args.cpu, engines)) if args.json
              else bench.batch_bench(sizes, duration, args.cpu, engines=engines))
    except ValueError as exc:  # a CPU this process may not use
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    return 0


def batch_figures(sizes: tuple[int, ...], duration_s: float, cpu: int | None,
                  engines: tuple[str, ...], topology: str = "triangle.yaml") -> dict[str, Any]:
    """``swarm bench batch --json``: the measured rows of :func:`bench.model.batch_bench`, and
    its verdict against the target, pinned to one core as it is."""
    import os

    from bringup_scripts.bench import model as bench
    from formation_core.batch import BatchError

    core = bench.pin_to_one_core(cpu)
    rows: list[dict[str, Any]] = []
    not_measured = {}
    for engine in engines:
        try:
            rows += bench.batch_throughput(sizes, duration_s, topology, engine)
        except BatchError as error:  # no compiler here: say so, measure the rest
            not_measured[engine] = str(error)
    best = max((r["per_s_cpu"] for r in rows), default=0.0)
    return {"topology": topology, "duration_s": duration_s, "cpu": core,
            "threads": {v: os.environ.get(v) for v in bench.THREAD_VARIABLES}, "rows": rows,
            "not_measured": not_measured, "best_per_s_cpu": best,
            "target_per_s_cpu": bench.THROUGHPUT_TARGET, "met": best >= bench.THROUGHPUT_TARGET}


def recorder(args: argparse.Namespace) -> int:
    """``swarm bench recorder``: :func:`bench.recorder.run`, or its figures as JSON."""
    from dataclasses import asdict

    from bringup_scripts.bench import recorder as bench_recorder
    from swarm_ros import dds

    if not args.json:
        return bench_recorder.run(args)
    try:
        config = bench_recorder.config_from_args(args)
        if config.keep is not None and config.keep.exists():
            raise bench_recorder.BenchError(f"--keep {config.keep}: already exists")
        result = bench_recorder.run_bench(config)
    except (bench_recorder.BenchError, dds.DdsConfigError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    config_data = {**asdict(config), "count": config.count,
                   "keep": None if config.keep is None else str(config.keep)}
    print(json_text({"config": config_data, "result": asdict(result)}), flush=True)
    complete = (result.drops == 0 and result.duplicates == 0 and result.publishers_acked
                and not result.recorder_error and result.recorded == config.count)
    return 1 if args.smoke and not complete else 0


def _fuzz(args: argparse.Namespace) -> int:
    from bringup_scripts import cli
    from bringup_scripts.bench import fuzz as bench_fuzz

    return bench_fuzz.run(args, cli.main)


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("bench", help="print measured figures (observer study, batch core, "
                                          "lockstep speed, scale of the graph, recorder throughput)")
    benches = p.add_subparsers(dest="what", required=True,
                               metavar="{observer,hops,batch,lockstep,scale,recorder,noise,slip-map,fuzz,kill}")
    json_help = "print the figures as JSON"
    q = benches.add_parser("observer", help="observer error against hops and rates (numpy)")
    q.add_argument("--hops", type=positive_int, default=5)
    q.add_argument("--rates", type=positive_float, nargs="+", default=[50.0, 100.0, 200.0])
    q.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds per run (default 30; the errors are taken after 2 s)")
    q.add_argument("--json", action="store_true", help=json_help)
    q.set_defaults(func=observer)
    q = benches.add_parser("hops", help="the last follower's observer error against hops, each "
                                        "observer mode (numpy; docs/observer.md)")
    q.add_argument("--hops", type=positive_int, nargs="+", default=[3, 15, 63])
    q.add_argument("--modes", nargs="+", choices=("paper", "delay_aware", "ordered"),
                   default=["paper", "delay_aware", "ordered"])
    q.add_argument("--rate", type=positive_float, default=50.0)
    q.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds per run (default 30, with --graphs 20; the errors "
                        "are taken after 2 s)")
    q.add_argument("--graphs", nargs="+", choices=("chain", "ring", "random"), default=None,
                   help="instead: swarm bench scale's topologies, every follower's largest "
                        "error and the formation RMSE after 10 s")
    q.add_argument("--robots", type=positive_int, default=64, help="with --graphs (default 64)")
    q.add_argument("--json", action="store_true", help=json_help)
    q.set_defaults(func=hops)
    q = benches.add_parser("batch", help="robot-steps/s of the batch core on one core")
    q.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds per run (default 10, --smoke 0.5)")
    q.add_argument("--runs", type=positive_int, default=None, metavar="B",
                   help="measure this batch size only (default: a few sizes)")
    q.add_argument("--smoke", action="store_true",
                   help="small batches and a short run, to check that it works")
    q.add_argument("--cpu", type=int, default=None,
                   help="the CPU to pin to (default: the first one allowed)")
    q.add_argument("--engine", choices=("numpy", "compiled", "both"), default=None,
                   help="the engine(s) to measure (default both)")
    q.add_argument("--json", action="store_true",
                   help=json_help + " (the measured rows and the verdict)")
    q.set_defaults(func=batch)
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
    from bringup_scripts.bench import fuzz as bench_fuzz
    from bringup_scripts.bench import kill as bench_kill
    from bringup_scripts.bench import noise as bench_noise

    q = benches.add_parser("fuzz", help="swarm check on mutated shipped topologies: refused, "
                                        "valid, crashes, slow (exit 1 on any crash or slow one)")
    bench_fuzz.add_arguments(q)
    q.set_defaults(func=_fuzz)

    q = benches.add_parser("kill", help="SIGKILL a real-time run N times: data lost, recovery "
                                        "(exit 1 over 0.1 s)")
    bench_kill.add_arguments(q)
    q.set_defaults(func=bench_kill.run)
    q = benches.add_parser("noise", help="slip identification and formation under pose noise, "
                                         "declared nowhere (lockstep, from bags)")
    bench_noise.add_arguments(q)
    q.set_defaults(func=bench_noise.run)
    from bringup_scripts.bench import slip_map as bench_slip_map

    q = benches.add_parser("slip-map", help="the shared slip map on patches.yaml: with and "
                           "without, saved, and a map that lies (lockstep, from bags)")
    bench_slip_map.add_arguments(q)
    q.set_defaults(func=bench_slip_map.run)
    q = benches.add_parser("recorder", help="sustained messages/s the recorder takes with no drop")
    bench_recorder.add_arguments(q)
    q.add_argument("--json", action="store_true", help=json_help)
    q.set_defaults(func=recorder)
