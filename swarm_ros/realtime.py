"""Real-time scheduling for the processes of a run: SCHED_FIFO, as robot stacks deploy it.

Under Linux's default scheduler (SCHED_OTHER) a robot's turn of a tick (its plant publishes
odometry, its observer and controller answer) can be cut by a time slice given to another of the
run's processes; on 2 cores with 4 host processes, a supervisor and a recorder, that is what
makes an odometry-to-command latency's p99 10-20 ms while its median is 0.3 ms. Under SCHED_FIFO
a thread runs until it blocks, and none of the run's threads (equal priority) preempts another:
a turn, once started, completes (BENCHMARKS.md: p99 0.6-0.7 ms at 64 robots).

:func:`enter` puts the calling thread under SCHED_FIFO before anything else starts: every thread
and process it starts afterwards (rclpy's and Fast DDS's threads, the host processes) inherits
it. It needs ``CAP_SYS_NICE`` or an ``rtprio`` limit at least the priority (``ulimit -r``; set in
``/etc/security/limits.d/``, as ros2_control's real-time setup does). The kernel keeps 5 % of every
second for everything else (``/proc/sys/kernel/sched_rt_runtime_us``), so a run that spins cannot
lock the machine.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import resource
import sys

DEFAULT_PRIORITY = 10  # above every SCHED_OTHER task, below the kernel's threaded IRQs (50)


class RealtimeError(RuntimeError):
    """Real-time scheduling was asked for and cannot be had; one line."""


def enter(priority: int = DEFAULT_PRIORITY) -> None:
    """Run the calling thread, and all it starts from now on, under SCHED_FIFO ``priority``."""
    if not hasattr(os, "sched_setscheduler"):
        raise RealtimeError("real-time scheduling (SCHED_FIFO) is not available on this platform")
    highest = os.sched_get_priority_max(os.SCHED_FIFO)
    if not 1 <= priority <= highest:
        raise RealtimeError(f"real-time priority must be in 1..{highest}, got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        shown = "unlimited" if limit == resource.RLIM_INFINITY else str(limit)
        raise RealtimeError(f"SCHED_FIFO priority {priority} is not permitted here: it needs "
                            f"CAP_SYS_NICE or an rtprio limit >= {priority} (ulimit -r is {shown})"
                            ) from None


def add_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--realtime`` (a flag: DEFAULT_PRIORITY) and ``--realtime-priority P`` on a command line,
    both into ``realtime``: None when absent; :func:`enter` checks the value. Not one option
    with an optional value: that would swallow a positional argument after it."""
    parser.add_argument("--realtime", action="store_const", const=DEFAULT_PRIORITY, default=None,
                        help=f"run {what} under SCHED_FIFO (priority {DEFAULT_PRIORITY}; needs "
                             "CAP_SYS_NICE or ulimit -r >= the priority)")
    parser.add_argument("--realtime-priority", type=int, dest="realtime", metavar="P",
                        help="--realtime at priority P (1..99)")


def enter_or_say(priority: int | None) -> bool:
    """:func:`enter` for a command asked ``--realtime priority`` (None: not asked, nothing to
    do); False after saying on stderr, in one line, why it cannot."""
    if priority is None:
        return True
    try:
        enter(priority)
    except RealtimeError as exc:
        print(f"swarm: error: --realtime: {exc}", file=sys.stderr)
        return False
    return True


def leave() -> None:
    """Back to the default scheduler (for work after the run, such as its report)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def policy(pid: int = 0) -> tuple[str, int]:
    """The scheduling policy and priority of ``pid`` (0: this thread): ("SCHED_FIFO", 10), say."""
    names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH",
                                         "SCHED_IDLE") if hasattr(os, n)}
    kind = os.sched_getscheduler(pid)
    return names.get(kind, str(kind)), os.sched_getparam(pid).sched_priority


def available(priority: int = DEFAULT_PRIORITY) -> str | None:
    """None if :func:`enter` would succeed here, else why not (tried in a child process, so that
    this one's scheduling stays as it is)."""
    import subprocess

    code = f"from swarm_ros import realtime\nrealtime.enter({int(priority)})"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if done.returncode == 0:
        return None
    lines = done.stderr.strip().splitlines()
    return lines[-1].removeprefix("swarm_ros.realtime.RealtimeError: ") if lines else "not permitted"
