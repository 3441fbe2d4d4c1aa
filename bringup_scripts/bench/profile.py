"""``swarm bench lockstep --profile``: where a lockstep tick's time goes, from one run.

The run's processes measure themselves (:mod:`swarm_ros.profile`): the hosts time their nodes'
callbacks, the codec, the DDS writes, the links and the tap; the supervisor (:func:`install`,
called by ``swarm run`` when ``SWARM_PROFILE`` is set) times its recorder, its barrier, its
clock and its executor. :func:`table` adds up every process's file and divides by the ticks.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from swarm_ros import profile as profiling

SECTIONS = ("message", "node", "loop", "supervisor")


def install() -> profiling.Profile | None:
    """Time the supervisor's side of the run (this process) if ``SWARM_PROFILE`` is set; its
    file is written when the process exits."""
    profile = profiling.start("supervisor", at_exit=True)
    if profile is None:
        return None
    from bringup_scripts.bags.recorder import Recorder
    from bringup_scripts.bringup import supervisor
    from bringup_scripts.bringup.barrier import Barrier
    from bringup_scripts.bringup.processes import TappedExecutor
    from sim_robot.clock import SimClock

    for owner, name, key in (
            (Barrier, "heard", ("supervisor", "barrier", "heard (per message)")),
            (Barrier, "answered", ("supervisor", "barrier", "answered")),
            (supervisor._Supervisor, "_on_message", ("supervisor", "recorder hook", "per message")),
            (supervisor._Supervisor, "_advance", ("supervisor", "clock", "advance")),
            (SimClock, "_publish_now", ("supervisor", "clock", "publish /clock")),
            (Recorder, "record_tapped", ("supervisor", "recorder", "tapped batch")),
            (Recorder, "_record_each", ("supervisor", "recorder", "DDS take")),
            (Recorder, "_append", ("supervisor", "recorder", "bag append")),
            (TappedExecutor, "spin_once", ("supervisor", "executor", "spin_once"))):
        profile.patch(owner, name, key, cpu=name == "spin_once")
    start, stop = SimClock.start, SimClock.stop

    def started(clock: SimClock) -> None:
        profile.begin()
        start(clock)

    def stopped(clock: SimClock) -> None:
        stop(clock)
        profile.mark(freeze=True)

    SimClock.start, SimClock.stop = started, stopped  # type: ignore[method-assign]
    return profile


def load(directory: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(directory.glob("*.json"))]


def table(processes: list[dict[str, Any]], ticks: int, messages: int) -> str:
    """The spans of every process, added up: µs a tick and a call, share of all CPU."""
    spans: dict[tuple[str, str, str], list[int]] = {}
    for proc in processes:
        for section, kind, stage, calls, ns in proc["spans"]:
            total = spans.setdefault((section, kind, stage), [0, 0])
            total[0] += calls
            total[1] += ns
    cpu = sum(p["cpu_ns"] for p in processes)
    rows = ["| section | what | stage | calls a tick | µs a call | µs a tick | share of CPU |",
            "|---|---|---|---|---|---|---|"]

    def row(section: str, what: str, stage: str, calls: float, ns: float) -> str:
        per_call = f"{ns / calls / 1e3:.1f}" if calls else "-"
        return (f"| {section} | {what} | {stage} | {calls / ticks:.1f} | {per_call} | "
                f"{ns / ticks / 1e3:.1f} | {100 * ns / cpu:.1f} % |")

    for section in SECTIONS:
        keyed = sorted(((k, v) for k, v in spans.items() if k[0] == section),
                       key=lambda kv: -kv[1][1])
        rows += [row(*key, *value) for key, value in keyed]
        if section == "message":  # the kinds' totals by stage
            for stage in sorted({k[2] for k, _ in keyed}):
                c = sum(v[0] for k, v in keyed if k[2] == stage)
                n = sum(v[1] for k, v in keyed if k[2] == stage)
                rows.append(row("message", "**all kinds**", stage, c, n))
    for role in sorted({p["role"] for p in processes}):
        mine = [p for p in processes if p["role"] == role]
        measured = sum(ns for p in mine for *_, ns in p["spans"])
        main = sum(p["main_thread_ns"] for p in mine)
        total = sum(p["cpu_ns"] for p in mine)
        rows.append(row("python", role, "main thread outside every span (take, dispatch, "
                        "loop)", 0, max(main - measured, 0)))
        rows.append(row("threads", role, "other threads (DDS receive, tap reader, bag file)",
                        0, max(total - main, 0)))
        rows.append(row("total", role, f"CPU of {len(mine)} process(es)", 0, total))
    return "\n".join([
        f"{len(processes)} processes, {ticks} ticks, {messages} messages recorded "
        f"({messages / ticks:.1f} a tick); CPU {cpu / 1e9:.2f} s ({cpu / ticks / 1e3:.0f} µs a "
        "tick). Spans are each function's own wall time (perf_counter), calls inside it to "
        "another timed function not counted; a profiled run is slower than a plain one.", "",
        *rows])
