"""How ``swarm bench scale`` measures a run from outside (:mod:`bringup_scripts.bench.scale`
says what and why): the figures, pure functions of the timestamps (:func:`clock_figures`,
:func:`latency_figures`); the probe node that keeps the DDS timestamps of ``/clock`` and of a few
robots' topics (:class:`Probe`); the sampler of the run's processes' CPU time and RSS in
``/proc`` (:class:`Sampler`)."""
from __future__ import annotations

import bisect
import math
import os
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from swarm_ros import topics

SAMPLE_PERIOD_S = 0.25
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


# -- figures (pure) ---------------------------------------------------------------------------

def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0..100, linear interpolation); NaN without values."""
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def clock_figures(ticks: Sequence[tuple[int, int]], rate_hz: float) -> dict[str, float]:
    """RTF and deadline misses from ``(stamp_ns, wall_ns)`` of each ``/clock`` tick.

    A tick is due one period (of wall time) after the previous one; a **miss** is a tick more
    than one period late on that schedule (a gap of more than two periods: a control period lost,
    never made up since the clock does not burst). Each stall counts once; the lateness a stall
    leaves behind shows in the RTF. Ticks are taken from the first after t = 0 (the clock
    publishes t = 0 when it starts and the first step one period later).
    """
    period_ns = 1e9 / rate_hz
    seen: dict[int, int] = {}
    for stamp, wall in ticks:
        if stamp > 0 and stamp not in seen:
            seen[stamp] = wall
    if len(seen) < 2:
        return {"ticks": float(len(seen)), "rtf": math.nan, "miss_pct": math.nan,
                "max_gap_ms": math.nan, "sim_s": math.nan, "wall_s": math.nan}
    stamps = sorted(seen)
    sim_ns = stamps[-1] - stamps[0]
    wall_ns = seen[stamps[-1]] - seen[stamps[0]]
    gaps = [seen[b] - seen[a] for a, b in zip(stamps, stamps[1:], strict=False)]
    misses = sum(1 for gap in gaps if gap > 2 * period_ns)
    return {"ticks": float(len(stamps)), "rtf": sim_ns / wall_ns if wall_ns > 0 else math.nan,
            "miss_pct": 100.0 * misses / len(gaps), "max_gap_ms": max(gaps) / 1e6,
            "sim_s": sim_ns / 1e9, "wall_s": wall_ns / 1e9}


@dataclass
class LatencyFigures:
    latencies_ms: list[float]
    answered: int  # odometry messages answered by their robot's controller
    late: int  # ... of which the command came after the robot's next odometry
    unanswered: int  # no answer stamped with that odometry's time at all


def latency_figures(odom: Sequence[tuple[int, int]], answers: Sequence[tuple[int, int]],
                    cmd_ns: Sequence[int], since_ns: int = 0,
                    until_ns: int | None = None) -> LatencyFigures:
    """Odometry-to-command latencies of one robot, from the DDS writers' timestamps.

    ``odom`` and ``answers`` are ``(stamp_ns, published_ns)`` of the robot's ``odom`` and
    ``slip_estimate`` (every controller publishes it, stamped with the odometry's time, right
    after the command that answers that odometry); ``cmd_ns`` the publication times of its
    ``cmd_vel`` (unstamped). The command answering odometry ``t`` is the last ``cmd_vel``
    published before the answer stamped ``t``; latency = its time - the odometry's. Only
    odometry published in ``[since_ns, until_ns]`` counts."""
    answered_at: dict[int, int] = {}
    for stamp, published in answers:
        answered_at.setdefault(stamp, published)
    commands = sorted(cmd_ns)
    ordered = sorted(dict(odom).items())
    out = LatencyFigures([], 0, 0, 0)
    for k, (stamp, published) in enumerate(ordered):
        if published < since_ns or (until_ns is not None and published > until_ns):
            continue
        answer = answered_at.get(stamp)
        if answer is None:
            out.unanswered += 1
            continue
        before = bisect.bisect_right(commands, answer) - 1
        command = commands[before] if before >= 0 and commands[before] >= published else answer
        out.answered += 1
        out.latencies_ms.append((command - published) / 1e6)
        if k + 1 < len(ordered) and command > ordered[k + 1][1]:
            out.late += 1
    return out


# -- measuring a run --------------------------------------------------------------------------

def _keep(out: list[int], _data: bytes, info: dict) -> None:
    out.append(info["source_timestamp"])


def _keep_stamped(out: list[tuple[int, int]], data: bytes, info: dict) -> None:
    from swarm_ros.cdr import raw_stamp_ns

    stamp = raw_stamp_ns(data)
    if stamp is not None:
        out.append((stamp, info["source_timestamp"]))


class Probe:
    """``/clock`` and a few robots' ``odom``/``cmd_vel`` with their DDS timestamps, spun in a
    thread of this process (own context, so runs in different domains do not meet)."""

    def __init__(self, domain: int, robots: list[str]) -> None:
        import rclpy
        from geometry_msgs.msg import Twist, Vector3Stamped
        from nav_msgs.msg import Odometry
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_scale_probe", context=self.context)
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.ticks: list[tuple[int, int, int]] = []  # (stamp, published, received) [ns]
        # (stamp, published) of odometry and answers; publication times of commands [ns]
        self.odom: dict[str, list[tuple[int, int]]] = {r: [] for r in robots}
        self.answers: dict[str, list[tuple[int, int]]] = {r: [] for r in robots}
        self.cmd: dict[str, list[int]] = {r: [] for r in robots}
        # two-argument callbacks get the MessageInfo (rclpy inspects the signature; its type
        # hints know only the one-argument form)
        subscribe: Any = self.node.create_subscription
        subscribe(Clock, topics.CLOCK, self._on_clock, deep, raw=True)
        for r in robots:
            subscribe(Odometry, topics.qualified(r, topics.ODOM),
                      partial(_keep_stamped, self.odom[r]), deep, raw=True)
            subscribe(Vector3Stamped, topics.qualified(r, topics.SLIP_ESTIMATE),
                      partial(_keep_stamped, self.answers[r]), deep, raw=True)
            subscribe(Twist, topics.qualified(r, topics.CMD_VEL), partial(_keep, self.cmd[r]),
                      deep, raw=True)
        self.clock_publishers = 0  # the most /clock publishers seen at once
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_clock(self, data: bytes, info: dict) -> None:
        from swarm_ros.cdr import raw_stamp_ns

        stamp = raw_stamp_ns(data)
        if stamp is not None:
            self.ticks.append((stamp, info["source_timestamp"], info["received_timestamp"]))

    def _spin(self) -> None:
        next_check = 0.0
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_check:  # a second clock: another run in this domain
                next_check = time.monotonic() + 0.5
                self.clock_publishers = max(self.clock_publishers,
                                            self.node.count_publishers(topics.CLOCK))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _children(pid: int) -> list[int]:
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            text = Path(f"/proc/{pid}/task/{task}/children").read_text()
            out += [int(c) for c in text.split()]
    except OSError:
        pass
    return out


def _process_tree(root: int) -> list[int]:
    pids, todo = [], [root]
    while todo:
        pid = todo.pop()
        pids.append(pid)
        todo += _children(pid)
    return pids


def _cpu_rss(pid: int) -> tuple[int, int] | None:
    """(utime + stime [clock ticks], VmRSS [kB]) of a live process, None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": field 3 onwards
    cpu = int(fields[11]) + int(fields[12])  # utime, stime: fields 14 and 15 of proc(5)
    match = re.search(r"^VmRSS:\s+(\d+)\s+kB", status, re.M)
    return cpu, int(match.group(1)) if match else 0


@dataclass
class _Sample:
    wall_ns: int
    cpu: dict[int, int]  # pid -> clock ticks
    rss_kb: dict[int, int]


class Sampler:
    def __init__(self, root: int) -> None:
        self.root = root
        self.samples: list[_Sample] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            cpu, rss = {}, {}
            for pid in _process_tree(self.root):
                got = _cpu_rss(pid)
                if got is not None:
                    cpu[pid], rss[pid] = got
            if cpu:
                self.samples.append(_Sample(time.time_ns(), cpu, rss))
            self._stop.wait(SAMPLE_PERIOD_S)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def figures(self, start_ns: int, end_ns: int, robots: int) -> dict[str, float]:
        """CPU [% of a core] and peak RSS [MB] per robot between two wall times."""
        inside = [s for s in self.samples if start_ns <= s.wall_ns <= end_ns]
        if len(inside) < 2:
            return {"cpu_pct_per_robot": math.nan, "cpu_pct_supervisor": math.nan,
                "rss_mb_per_robot": math.nan,
                    "rss_mb_supervisor": math.nan, "processes": math.nan}
        first, last = inside[0], inside[-1]
        gained = sum(last.cpu[p] - first.cpu.get(p, 0) for p in last.cpu)
        wall_s = (last.wall_ns - first.wall_ns) / 1e9
        peak = max(sum(s.rss_kb.values()) for s in inside)
        supervisor = last.cpu.get(self.root, 0) - first.cpu.get(self.root, 0)
        return {"cpu_pct_per_robot": 100.0 * gained / CLOCK_TICKS_PER_S / wall_s / robots,
                "cpu_pct_supervisor": 100.0 * supervisor / CLOCK_TICKS_PER_S / wall_s,
                "rss_mb_per_robot": peak / 1024.0 / robots,
                "rss_mb_supervisor": max(s.rss_kb.get(self.root, 0) for s in inside) / 1024.0,
                "processes": float(max(len(s.cpu) for s in inside))}


