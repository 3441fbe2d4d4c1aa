"""``swarm bench WHAT``: measured figures (observer study, batch core, lockstep speed, scale of
the graph, recorder throughput); the benchmarks themselves are in :mod:`bringup_scripts.bench`."""
from __future__ import annotations

import argparse
import sys

from bringup_scripts.cli.arguments import positive_float, positive_int


def handle(args: argparse.Namespace) -> int:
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


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("bench", help="print measured figures (observer study, batch core, "
                                          "lockstep speed, scale of the graph, recorder throughput)")
    benches = p.add_subparsers(dest="what", required=True,
                               metavar="{observer,batch,lockstep,scale,recorder}")
    q = benches.add_parser("observer", help="observer error against hops and rates (numpy)")
    q.add_argument("--hops", type=int, default=5)
    q.add_argument("--rates", type=float, nargs="+", default=[50.0, 100.0, 200.0])
    q.add_argument("--duration", type=positive_float, default=None,
                   help="simulated seconds per run (default 30)")
    q.set_defaults(func=handle)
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
    q.set_defaults(func=handle)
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
