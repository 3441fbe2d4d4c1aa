"""``swarm bench``: figures that are measured, not asserted (benchmarks print their numbers).

``swarm bench observer``: how the distributed observer's error grows with hops and falls with
rate, printed observer (inputs held over a step) against the delay-aware one, on a chain
leader -> f1 -> ... -> fN following the paper's Part 2 leader, in the numpy reference model (which
the graph reproduces exactly in lockstep).

``swarm bench batch``: robot-steps per second of the batch core (formation_core/batch.py) on one
core, numpy and compiled (batch_engine/kernel.py) engines, for a few batch sizes
(``--smoke``: small ones, so that CI keeps it working).
"""
from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from bringup_scripts.bringup.topology_file import NODE_KINDS
from bringup_scripts.bringup.topology_parser import parse_topology
from formation_core.swarm_model import simulate_swarm
from swarm_ros import params


def chain_topology(hops: int, rate_hz: float) -> Any:
    robots = [{"name": "leader", "role": "leader", "initial_pose": [0.0, 0.0, 0.0],
               "reference": {"initial_pose": [0.0, 0.0, 0.0],
                             "profile": {"type": "triangle", "v_amp": 1.0, "w_amp": 1.0}}}]
    robots += [{"name": f"f{k}", "role": "follower", "initial_pose": [-0.4 * k, 0.0, 0.0],
                "offset": [-0.4 * k, 0.0]} for k in range(1, hops + 1)]
    edges = ["leader -> f1"] + [f"f{k} -> f{k + 1}" for k in range(1, hops)]
    data = {"name": f"chain{hops}", "rate_hz": rate_hz, "defaults": {"slip": {"left": 1.5,
            "right": 1.5}}, "robots": robots, "edges": edges}
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    return parse_topology(data, f"chain{hops}", defaults, set_by_topology=params.SET_BY_TOPOLOGY)


def observer_errors(hops: int, rate_hz: float, mode: str | bool = "ordered",
                    duration_s: float = 30.0):
    """RMS after 2 s of (position m, v m/s, omega rad/s) errors per hop, observer ``mode``
    (ordered, delay_aware or paper; True / False: delay_aware / paper, as before modes)."""
    if isinstance(mode, bool):
        mode = "delay_aware" if mode else "paper"
    topo = chain_topology(hops, rate_hz)
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    defaults["observer"] = {**defaults["observer"], "mode": mode}
    run = simulate_swarm(params.swarm_config(topo, defaults), duration_s)
    late = run.time_s >= 2.0
    truth = np.column_stack([run.pose[:, 0], run.twist[:, 0]])  # x, y, theta, v, omega
    out = []
    for k in range(1, hops + 1):
        e = run.estimate[late, k] - truth[late]
        out.append((float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
                    float(np.sqrt(np.mean(e[:, 3] ** 2))), float(np.sqrt(np.mean(e[:, 4] ** 2)))))
    return out


OBSERVER_MODES = ("paper", "delay_aware", "ordered")  # formation_core.observer.ObserverMode
MODE_LABELS = {"paper": "printed (held)", "delay_aware": "delay-aware", "ordered": "ordered"}


def observer_study(hops: int = 5, rates: tuple[float, ...] = (50.0, 100.0, 200.0),
                   duration_s: float = 30.0) -> str:
    lines = [f"Observer RMS error after 2 s on a chain of {hops} followers (triangle leader, "
             f"{duration_s:g} s, numpy reference model)", "",
             "| rate | observer | " + " | ".join(f"hop {k}" for k in range(1, hops + 1)) + " |",
             "|---|---|" + "---|" * hops]
    for rate in rates:
        for mode in OBSERVER_MODES:
            errs = observer_errors(hops, rate, mode, duration_s)
            cells = [f"{p:.4f} m, {v:.4f} m/s, {w:.4f} rad/s" for p, v, w in errs]
            lines.append(f"| {rate:g} Hz | {MODE_LABELS[mode]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


HOP_COUNTS = (3, 15, 63)


def hop_errors(hop_counts: tuple[int, ...] = HOP_COUNTS, rate_hz: float = 50.0,
               duration_s: float = 30.0, modes: tuple[str, ...] = OBSERVER_MODES
               ) -> list[dict[str, Any]]:
    """The last follower's RMS errors after 2 s on chains of ``hop_counts`` hops, per mode."""
    rows = []
    for mode in modes:
        for hops in hop_counts:
            p, v, w = observer_errors(hops, rate_hz, mode, duration_s)[-1]
            rows.append({"observer": mode, "hops": hops, "position_m": p, "v_mps": v,
                         "omega_radps": w})
    return rows


def hops_table(rows: list[dict[str, Any]], rate_hz: float, duration_s: float) -> str:
    """``swarm bench hops``: the rows of :func:`hop_errors` as a table, a mode per line."""
    counts = sorted({r["hops"] for r in rows})
    lines = [f"Observer RMS error after 2 s of the last follower of a chain, against hops "
             f"(triangle leader, slip 1.5, {rate_hz:g} Hz, {duration_s:g} s, numpy model)", "",
             "| observer | " + " | ".join(f"{n} hops" for n in counts) + " |",
             "|---|" + "---|" * len(counts)]
    for mode in dict.fromkeys(r["observer"] for r in rows):
        cells = {r["hops"]: (f"{r['position_m']:.2g} m, {r['v_mps']:.2g} m/s, "
                             f"{r['omega_radps']:.2g} rad/s")
                 for r in rows if r["observer"] == mode}
        lines.append(f"| {MODE_LABELS.get(mode, mode)} | "
                     + " | ".join(cells.get(n, "") for n in counts) + " |")
    return "\n".join(lines)


def graph_errors(graph: str, robots: int, mode: str, duration_s: float = 20.0) -> dict[str, Any]:
    """``swarm bench scale``'s topology ``graph`` of ``robots`` in the numpy model (which the
    lockstep graph reproduces), observer ``mode``: the largest estimate errors over every
    follower after 2 s (against the leader's odometry) and the formation RMSE after 10 s."""
    from bringup_scripts.bench.scale import topology_data
    from formation_core import metrics

    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    topo = parse_topology(topology_data(graph, robots), f"{graph}{robots}", defaults,
                          set_by_topology=params.SET_BY_TOPOLOGY)
    defaults["observer"] = {**defaults["observer"], "mode": mode}
    run = simulate_swarm(params.swarm_config(topo, defaults), duration_s)
    late = run.time_s >= 2.0
    truth = np.column_stack([run.pose[:, 0], run.twist[:, 0]])
    e = run.estimate[late, 1:] - truth[late, None, :]
    slots = run.time_s >= 10.0
    gap = run.pose[slots, :1, :2] + run.offset_world[slots, 1:] - run.pose[slots, 1:, :2]
    return {"graph": graph, "robots": robots, "observer": mode,
            "position_max_m": float(np.nanmax(np.hypot(e[..., 0], e[..., 1]))),
            "omega_max_radps": float(np.nanmax(np.abs(e[..., 4]))),
            "formation_rmse_after_10s_m": float(np.sqrt(np.mean(
                metrics.position_error(gap, 0.0) ** 2))) if slots.any() else math.nan}


def graphs_table(rows: list[dict[str, Any]], duration_s: float) -> str:
    """``swarm bench hops --graphs``: the rows of :func:`graph_errors` as a table."""
    lines = [f"Observer and formation on swarm bench scale's topologies ({duration_s:g} s, numpy "
             "model; estimate errors: the largest over every follower after 2 s)", "",
             "| graph | robots | observer | position error | omega error | formation RMSE after 10 s |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['graph']} | {r['robots']} | {MODE_LABELS.get(r['observer'], r['observer'])} "
                     f"| {r['position_max_m']:.3g} m | {r['omega_max_radps']:.3g} rad/s "
                     f"| {r['formation_rmse_after_10s_m']:.4f} m |")
    return "\n".join(lines)


# ``swarm bench batch``: throughput of the batch core (formation_core/batch.py) on one core.

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
BATCH_SIZES = (1, 10, 100, 1000, 4000, 16000)
ENGINES = ("numpy", "compiled")
SMOKE_SIZES = (1, 8, 64)
THROUGHPUT_TARGET = 1e7  # robot-steps/s on one core (issue 6)
TRIG_PER_ROBOT_STEP = 18.8  # sin + cos elements per robot-step on triangle.yaml, counted (docs/batch.md)


def single_threaded_env() -> dict[str, str]:
    """The environment for a benchmark child: every BLAS/OpenMP pool at one thread."""
    return {**os.environ, **{name: "1" for name in THREAD_VARIABLES}}


def is_single_threaded() -> bool:
    return all(os.environ.get(name) == "1" for name in THREAD_VARIABLES)


def pin_to_one_core(cpu: int | None = None) -> int:
    """Pin this process to one CPU (the first it may use, unless ``cpu`` is given); return it."""
    allowed = sorted(os.sched_getaffinity(0))
    chosen = allowed[0] if cpu is None else cpu
    if chosen not in allowed:
        raise ValueError(f"--cpu {chosen}: this process may use CPUs {allowed}")
    os.sched_setaffinity(0, {chosen})
    return chosen


def libm_sin_ns(size: int = 200_000) -> float:
    """numpy float64 sin cost per element [ns] here (CPU time), on headings in (-pi, pi]."""
    angles = np.random.default_rng(0).uniform(-np.pi, np.pi, size)
    out = np.empty_like(angles)
    best = float("inf")
    for _ in range(5):
        start = time.process_time()
        np.sin(angles, out=out)
        best = min(best, time.process_time() - start)
    return best / size * 1e9


def batch_throughput(sizes: tuple[int, ...], duration_s: float, topology: str = "triangle.yaml",
                     engine: str = "numpy", repeats: int = 2) -> list[dict[str, Any]]:
    """Robot-steps per second of :func:`formation_core.batch.simulate_batch` with ``engine``
    for each batch size (best of ``repeats``); a robot-step is one robot advanced by one control
    period (plant, observer, controller, metrics), counted as runs x robots x periods. A
    compiled kernel is built (or loaded) before anything is timed."""
    from batch_engine import simulate_batch
    from bringup_scripts.bringup import topology_file
    from formation_core.batch import runs_of

    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    config = params.swarm_config(topology_file.load(topology), defaults)
    if engine == "compiled":
        simulate_batch(runs_of(config, 1), 0.5, engine="compiled")
    rows = []
    for size in sizes:
        runs = runs_of(config, size)
        cpu = wall = float("inf")
        steps = 0
        for _ in range(repeats):
            wall0, cpu0 = time.perf_counter(), time.process_time()
            steps = simulate_batch(runs, duration_s, engine=engine).robot_steps
            cpu = min(cpu, time.process_time() - cpu0)
            wall = min(wall, time.perf_counter() - wall0)
        rows.append({"engine": engine, "runs": size, "robots": size * len(runs.names),
                     "robot_steps": steps, "cpu_s": cpu, "wall_s": wall, "per_s_cpu": steps / cpu,
                     "per_s_wall": steps / wall})
    return rows


def kernel_build(topology: str) -> dict[str, Any]:
    """What building the compiled kernel of ``topology`` costs here, measured with an empty
    kernel cache (a temporary one): seconds, live nodes of its trace, library size."""
    import tempfile
    from pathlib import Path

    from batch_engine import kernel as batch_kernel
    from bringup_scripts.bringup import topology_file
    from formation_core import batch

    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    config = params.swarm_config(topology_file.load(topology), defaults)
    lay = batch.layout(config)
    h = 1.0 / config.rate_hz
    previous = os.environ.get("SWARM_KERNEL_CACHE")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SWARM_KERNEL_CACHE"] = cache
        try:
            source = batch_kernel.source_for(config, lay, h)
            start = time.perf_counter()
            batch_kernel.build(source.text)
            seconds = time.perf_counter() - start
            size = sum(f.stat().st_size for f in Path(cache).glob("*.so"))
        finally:
            if previous is None:
                os.environ.pop("SWARM_KERNEL_CACHE", None)
            else:
                os.environ["SWARM_KERNEL_CACHE"] = previous
    return {"seconds": seconds, "nodes": source.nodes, "bytes": size}


def batch_bench(sizes: tuple[int, ...], duration_s: float, cpu: int | None = None,
                topology: str = "triangle.yaml", engines: tuple[str, ...] = ("numpy", "compiled")) -> str:
    """The ``swarm bench batch`` report: pins to one core, measures each engine, formats."""
    from formation_core.batch import BatchError

    core = pin_to_one_core(cpu)
    rows: list[dict[str, Any]] = []
    notes = []
    for engine in engines:
        try:
            rows += batch_throughput(sizes, duration_s, topology, engine)
        except BatchError as error:  # no compiler here: say so, measure the rest
            notes.append(f"{engine}: not measured: {error}")
    threads = ", ".join(f"{v}={os.environ.get(v, 'unset')}" for v in THREAD_VARIABLES)
    lines = [f"Batch core throughput on {topology}, {duration_s:g} s simulated per run, "
             f"pinned to CPU {core}, {threads}",
             "",
             "| engine | runs | robots | robot-steps | CPU time | wall time | robot-steps/s (CPU) "
             "| robot-steps/s (wall) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['engine']} | {r['runs']:d} | {r['robots']:d} | {r['robot_steps']:d} "
                     f"| {r['cpu_s']:.3f} s | {r['wall_s']:.3f} s | {r['per_s_cpu']:.3g} "
                     f"| {r['per_s_wall']:.3g} |")
    lines += ["", *notes] if notes else [""]
    for engine in engines:
        measured = [r["per_s_cpu"] for r in rows if r["engine"] == engine]
        if measured:
            lines.append(f"best {engine}: {max(measured):.3g} robot-steps/s (CPU time)")
    best = max((r["per_s_cpu"] for r in rows), default=0.0)
    verdict = "met" if best >= THROUGHPUT_TARGET else "not met"
    lines.append(f"best: {best:.3g} robot-steps/s (CPU time); target {THROUGHPUT_TARGET:.0e}: {verdict}")
    if "numpy" in engines:
        sin_ns = libm_sin_ns()
        lines.append(f"numpy float64 sin here: {sin_ns:.1f} ns per element (libm, one element at a "
                     f"time); at {TRIG_PER_ROBOT_STEP} sines and cosines per robot-step (triangle.yaml, "
                     f"docs/batch.md) they alone cap the numpy engine at "
                     f"{1e9 / (TRIG_PER_ROBOT_STEP * sin_ns):.2g} robot-steps/s")
    if "compiled" in engines and not notes:
        built = kernel_build(topology)
        robots = rows[0]["robots"] // rows[0]["runs"]
        lines.append(f"compiled kernel of {topology}: {built['nodes']} operations per run ({robots} "
                     f"robots) and tick, built in {built['seconds']:.1f} s "
                     f"({built['bytes'] / 1024:.0f} KiB) with "
                     f"an empty kernel cache, then loaded from it (not in the times above)")
    return "\n".join(lines)
