"""The supervisor's processes: a host process of the run (:class:`Host`, started as
``python -m bringup_scripts.bringup.host``), the executor that records what the hosts' taps hand
over (:class:`TappedExecutor`), and the watchdog of a shutdown that hangs, with the stacks that
say where (:class:`TeardownWatchdog`, :func:`stacks_on_sigusr1`)."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bringup_scripts.bringup.options import RunError
from swarm_ros import dds
from swarm_ros import tap as tap_module
from swarm_ros.tap import TapReader

TEARDOWN_TIMEOUT_S = 30.0  # shutting down longer than this: say so, and exit
DUMP_WAIT_S = 0.5  # a hung process asked for its stacks (SIGUSR1) gets this long to write them
HOST_STOP_TIMEOUT_S = 5.0
TAP_POLL_S = 0.001  # with host taps: the longest the supervisor waits before DDS gets a turn


def stacks_on_sigusr1() -> None:
    """SIGUSR1 writes this process's Python stacks to stderr (a hung run can be asked where it
    is: ``kill -USR1 PID``; the tests do it before they kill a run that timed out)."""
    import faulthandler

    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)


class TappedExecutor:
    """The supervisor's executor when the hosts' messages come through taps: each turn runs
    what DDS has ready, then waits for the tap readers (at most TAP_POLL_S, so that DDS, timers
    and the caller's loop still get a turn that often) and records what they queued, all in
    this thread. rclpy 7.1's EventsExecutor has no guard conditions to be woken by instead."""

    def __init__(self, executor: Any,
                 record: Callable[[list[tuple[str, str, bytes]]], object]) -> None:
        self._executor, self._record = executor, record
        self._queued: deque[list[tuple[str, str, bytes]]] = deque()  # from the tap readers
        self._ready = threading.Event()  # a tap reader queued something

    def deliver(self, items: list[tuple[str, str, bytes]]) -> None:
        """A tap reader's thread: queue what a host published, wake the executor's thread (what
        comes after the drain is not recorded, as a DDS message after it would not be)."""
        self._queued.append(items)
        self._ready.set()

    def spin_once(self, timeout_sec: float | None = None) -> None:
        self._executor.spin_once(timeout_sec=0.0)
        wait = TAP_POLL_S if timeout_sec is None else min(timeout_sec, TAP_POLL_S)
        if self._ready.wait(wait):
            self._ready.clear()  # before recording: what is queued meanwhile sets it again
            queued = self._queued
            while queued:
                self._record(queued.popleft())

    def __getattr__(self, name: str) -> Any:  # add_node, shutdown, ...: the executor's
        return getattr(self._executor, name)


class Host:
    """One host process; its stderr goes to ``<bag>/logs``, its stdout says READY."""

    def __init__(self, args: list[str], bag_dir: Path, restart: int = 0,
                 tap: Callable[[list[tuple[str, str, bytes]]], None] | None = None) -> None:
        log_dir = bag_dir.parent / f"{bag_dir.name}.logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        self.args, self.restarts = args, restart
        self.robots = args[args.index("--robots") + 1].split(",") if "--robots" in args else []
        self.died_ns: int | None = None  # simulated time of its death (a --kill's tick)
        self.reported = False  # its death was said
        self.name = "host" + ("_" + args[-1] if "--node-index" in args else "") + (
            "_" + args[args.index("--robots") + 1].replace(",", "_") if "--robots" in args
            and "--node-index" not in args else "")
        if "--kinds" in args:
            self.name += "_" + args[args.index("--kinds") + 1]
        self.log_path = log_dir / (f"{self.name}.log" if not restart else
                                   f"{self.name}.restart{restart}.log")
        self._log = self.log_path.open("wb")
        self.tapped: dict[str, str] = {}  # topic -> type its tap hands us (host.TAPPED)
        self.tap_reader: TapReader | None = None
        tap_args: list[str] = []
        write_end = -1
        if tap is not None:  # swarm_ros/tap.py: its messages come through a pipe of their own
            read_end, write_end = os.pipe()
            tap_module.widen(write_end)
            tap_args = ["--tap-fd", str(write_end)]
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "bringup_scripts.bringup.host", *args, *tap_args],
                stdout=subprocess.PIPE, stderr=self._log, env=dds.environment(),
                start_new_session=True,  # Ctrl-C reaches the supervisor only; it stops hosts in order
                pass_fds=(write_end,) if tap is not None else (),
            )
        finally:
            if tap is not None:
                os.close(write_end)
        if tap is not None:
            self.tap_reader = TapReader(read_end, tap, name=f"tap-{self.name}")
        self._interrupted = False
        self.started_wall = time.monotonic()
        self.ready = threading.Event()
        self.matched = threading.Event()  # every subscription heard a publisher (host.MATCHED)
        self.readers: dict[str, int] = {}  # ... and its subscriptions, by topic
        self.served = threading.Event()  # the other bringups' readers hear it (host.SERVED)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            word, _, rest = line.strip().partition(b" ")
            if word == b"TAPPED":
                with contextlib.suppress(ValueError, AttributeError):
                    self.tapped = {str(t): str(k) for t, k in json.loads(rest or b"{}").items()}
            elif word == b"READY":
                self.ready.set()
            elif word == b"MATCHED":
                with contextlib.suppress(ValueError, AttributeError):  # then none announced
                    self.readers = {str(t): int(n) for t, n in json.loads(rest or b"{}").items()}
                self.matched.set()
            elif word == b"SERVED":
                self.served.set()

    def check(self) -> None:
        code = self.proc.poll()
        if code is not None:
            raise RunError(f"{self.name} exited with code {code}: {self.last_error()}")

    def last_error(self) -> str:
        self._log.flush()
        lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("error:")]
        return (errors or lines or ["no output"])[-1]

    def dump_stacks(self) -> None:
        """Ask a hung host to write its Python stacks into its log (faulthandler, SIGUSR1)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGUSR1)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(DUMP_WAIT_S)

    def interrupt(self) -> None:
        """Ask the host to stop (SIGINT, once) without waiting for it: :meth:`stop` waits."""
        if self.proc.poll() is None and not self._interrupted:
            self._interrupted = True
            self.proc.send_signal(signal.SIGINT)

    def stop(self) -> None:
        self.interrupt()
        if self.proc.poll() is None:
            try:
                self.proc.wait(HOST_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(HOST_STOP_TIMEOUT_S)
        self._log.close()


class TeardownWatchdog:
    """Ends a shutdown that hangs (seen in rclpy and Fast DDS after a SIGKILLed peer): after
    TEARDOWN_TIMEOUT_S it writes the supervisor's stacks beside the bag, says so in one line,
    and exits with code 3; the bag is closed first, so nothing recorded is lost."""

    def __init__(self, bag_dir: Path) -> None:
        import faulthandler

        self.bag_closed = False
        log_dir = bag_dir.parent / f"{bag_dir.name}.logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stacks = log_dir / "supervisor.stacks.txt"
        self._timer = threading.Timer(TEARDOWN_TIMEOUT_S, self._fire)
        self._timer.daemon = True
        self._timer.start()
        # the backstop, for a hang that holds the GIL (the timer could not run): faulthandler's
        # own thread exits (code 1) without needing the interpreter. It dumps the stacks on
        # stderr, where they are seen: in a file beside the bag they went unread, and an exit 1
        # with nothing said (3 of 4 full suites here, each in a different graph test) could not
        # be told from any other failure
        try:
            self._backstop = os.fdopen(os.dup(2), "w")
        except OSError:  # no stderr at all: beside the bag, then
            self._backstop = self.stacks.with_suffix(".backstop.txt").open("w")
        faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S + 5.0, file=self._backstop,
                                          exit=True)

    def cancel(self) -> None:
        import faulthandler

        self._timer.cancel()
        faulthandler.cancel_dump_traceback_later()
        self._backstop.close()

    def _fire(self) -> None:
        import faulthandler

        stacks = self.stacks
        with contextlib.suppress(OSError), stacks.open("w") as out:
            faulthandler.dump_traceback(out, all_threads=True)
        print(f"swarm: error: shutting down took more than {TEARDOWN_TIMEOUT_S:g} s "
              f"({'the bag is closed' if self.bag_closed else 'the bag may be incomplete'}; "
              f"stacks in {stacks}): exiting", file=sys.stderr, flush=True)
        os._exit(3)

