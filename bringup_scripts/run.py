"""``swarm run``: start a swarm from a topology file, record it, stop it, report from the bag.

The supervisor (this process) owns the simulation clock and the recorder; the robots' nodes run in
host processes (one for all by default, or one per node). Order of a run:

1. start the recorder and the clock (paused at t = 0), then the host process(es);
2. wait, bounded, until every host reports READY, every expected topic reaches the recorder and
   every plant hears the clock;
3. advance the clock until ``duration`` (paced by the wall clock, or in lockstep: each tick once
   every robot's controller has answered the last one); a SIGINT/SIGTERM ends the run early;
4. stop the clock (nothing new is published), drain the recorder, stop the hosts, close the bag;
5. compute the metrics from the bag alone and print them.
"""
from __future__ import annotations

import datetime as _dt
import math
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from bringup_scripts import plan, topology_file
from bringup_scripts.bag import BagWriter
from swarm_ros import convert, dds, topics

READY_TIMEOUT_S = 30.0
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 3.0
HOST_STOP_TIMEOUT_S = 5.0
LOCKSTEP_TIMEOUT_S = 2.0  # wall time a robot may take to answer one tick before it is given up


class RunError(RuntimeError):
    """A run that could not start or finish; the message is one line."""


@dataclass
class RunOptions:
    duration_s: float | None = None
    out_dir: Path = Path("runs")
    speed: float = 1.0
    process_per_node: bool = False
    quiet: bool = False
    domain_id: int | None = None
    run_name: str | None = None
    lockstep: bool = False
    speed_given: bool = False
    executor: str = "events"


@dataclass
class RunResult:
    bag_dir: Path
    sim_time_s: float
    wall_time_s: float
    interrupted: bool
    messages: int


def _say(options: RunOptions, text: str) -> None:
    if not options.quiet:
        print(text, file=sys.stderr, flush=True)


def run(topology_path: str, options: RunOptions) -> RunResult:
    topology = topology_file.load(topology_path)
    path = topology_file.resolve(topology_path)
    duration_s = options.duration_s if options.duration_s is not None else topology.duration_s
    if not duration_s > 0:
        raise RunError(f"--duration must be > 0, got {duration_s}")
    if not options.speed > 0:
        raise RunError(f"--speed must be > 0, got {options.speed}")
    stamp = _dt.datetime.now().strftime("%Y%m%d_%H%M%S")
    bag_dir = Path(options.out_dir) / (options.run_name or f"{topology.name}_{stamp}")
    expected = plan.recorded_topics(topology)
    launches = plan.plan_nodes(topology)
    # every node's time source hears /clock, and so do the plants and reference robots themselves
    clock_listeners = len(launches) + sum(
        n.kind in ("sim_robot", "reference_robot", "observer_node") for n in launches)

    dds.configure(options.domain_id)
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    from bringup_scripts.recorder import Recorder
    from sim_robot.clock import SimClock

    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    executor = (EventsExecutor(context=context) if options.executor == "events"
                else SingleThreadedExecutor(context=context))
    hosts: list[_Host] = []
    barrier = _Barrier([topics.qualified(r.name, topics.SLIP_ESTIMATE) for r in topology.robots])
    writer = BagWriter(bag_dir)
    clock = recorder = None
    wall_start = time.monotonic()
    try:
        # One /clock tick per control period: the plant publishes odometry on the tick and the
        # controllers answer before the next one, so commands apply with no simulated delay.
        step_ns = int(round(convert.NS_PER_S / topology.rate_hz))
        pace = options.speed if (options.speed_given or not options.lockstep) else math.inf
        clock = SimClock(step_ns, pace, lockstep=options.lockstep, context=context)
        duration_ns = int(round(duration_s * convert.NS_PER_S))

        def on_message(topic: str, data: bytes) -> None:
            # lockstep: the answer that completes a tick releases the next one at once
            if barrier.heard(topic, data) and options.lockstep and clock.now_ns < duration_ns \
                    and not stop.is_set() and barrier.answered(clock.now_ns) \
                    and clock.may_advance():
                clock.advance()

        recorder = Recorder(writer, expected, log_time_ns=lambda: clock.now_ns,
                            on_message=on_message, context=context)
        executor.add_node(clock)
        executor.add_node(recorder)
        commands = ([[str(path), "--node-index", str(k)] for k in range(len(launches))]
                    if options.process_per_node else [[str(path)]])
        commands = [[*c, "--executor", options.executor] for c in commands]
        hosts = [_Host(args, bag_dir) for args in commands]
        _say(options, f"swarm: {topology.name}: {len(launches)} nodes in {len(hosts)} process(es), "
                      f"recording to {bag_dir}")
        _wait_ready(executor, hosts, recorder, clock, clock_listeners, stop)
        recorder.register_expected()
        clock.start()
        sim_start_wall = time.monotonic()
        next_report = sim_start_wall + 1.0
        tick_wall = time.monotonic()
        while clock.now_ns < duration_ns and not stop.is_set():
            before = clock.now_ns
            executor.spin_once(timeout_sec=0.01 if options.lockstep else 0.05)
            if options.lockstep:
                if clock.now_ns != before:
                    tick_wall = time.monotonic()
                elif barrier.answered(clock.now_ns) and clock.may_advance():
                    clock.advance()  # the speed cap held it back, or the run just started
                    tick_wall = time.monotonic()
                elif time.monotonic() - tick_wall > LOCKSTEP_TIMEOUT_S:
                    for topic in barrier.give_up(clock.now_ns):
                        _say(options, f"swarm: {topic} did not answer t = "
                                      f"{clock.now_ns / convert.NS_PER_S:.2f} s within "
                                      f"{LOCKSTEP_TIMEOUT_S:.0f} s: no longer waited for")
                    tick_wall = time.monotonic()
            for host in hosts:
                host.check()
            if time.monotonic() >= next_report:
                next_report += 1.0
                sim_s = clock.now_ns / convert.NS_PER_S
                rtf = sim_s / max(time.monotonic() - sim_start_wall, 1e-9)
                _say(options, f"  t = {sim_s:6.1f} s / {duration_s:.0f} s   "
                              f"real-time factor {rtf:4.2f}   {recorder.received} msgs")
        clock.stop()
        _drain(executor, recorder)
        return RunResult(bag_dir, clock.now_ns / convert.NS_PER_S, time.monotonic() - wall_start,
                         stop.is_set(), recorder.received)
    finally:
        for host in hosts:
            host.stop()
        writer.close()
        executor.shutdown()
        for node in (clock, recorder):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _Barrier:
    """Lockstep bookkeeping: the latest stamp each controller has answered (``slip_estimate`` is
    published, stamped with the odometry's time, on every answer)."""

    def __init__(self, answer_topics: list[str]) -> None:
        self._latest = {t: -1 for t in answer_topics}
        self._given_up: set[str] = set()

    def heard(self, topic: str, data: bytes) -> bool:
        """Note an answer; True when ``topic`` is one of the controllers' answer topics."""
        if topic not in self._latest or len(data) < 12:
            return False
        sec, nanosec = struct.unpack_from("<iI", data, 4)  # CDR LE header, then the stamp
        stamp = sec * convert.NS_PER_S + nanosec
        if stamp > self._latest[topic]:
            self._latest[topic] = stamp
            self._given_up.discard(topic)  # it answers again: wait for it again
        return True

    def answered(self, now_ns: int) -> bool:
        return all(s >= now_ns for t, s in self._latest.items() if t not in self._given_up)

    def give_up(self, now_ns: int) -> list[str]:
        late = [t for t, s in self._latest.items() if s < now_ns and t not in self._given_up]
        self._given_up.update(late)
        return late


class _Host:
    """One host process; its stderr goes to ``<bag>/logs``, its stdout says READY."""

    def __init__(self, args: list[str], bag_dir: Path) -> None:
        log_dir = bag_dir.parent / f"{bag_dir.name}.logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        self.name = "host" + ("_" + args[-1] if "--node-index" in args else "")
        self.log_path = log_dir / f"{self.name}.log"
        self._log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bringup_scripts.host", *args],
            stdout=subprocess.PIPE, stderr=self._log, env=dds.environment(),
            start_new_session=True,  # Ctrl-C reaches the supervisor only; it stops hosts in order
        )
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip() == b"READY":
                self.ready.set()

    def check(self) -> None:
        code = self.proc.poll()
        if code is not None:
            raise RunError(f"{self.name} exited with code {code}: {self.last_error()}")

    def last_error(self) -> str:
        self._log.flush()
        lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("error:")]
        return (errors or lines or ["no output"])[-1]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(HOST_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(HOST_STOP_TIMEOUT_S)
        self._log.close()


def _wait_ready(executor, hosts, recorder, clock, clock_listeners, stop) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not stop.is_set():
        for host in hosts:
            host.check()
        missing = recorder.unmatched()
        listeners = clock.clock_subscribers()
        if all(h.ready.is_set() for h in hosts) and not missing and listeners >= clock_listeners:
            return
        if time.monotonic() > deadline:
            waiting = [h.name for h in hosts if not h.ready.is_set()]
            what = (f"hosts {waiting} not ready" if waiting else
                    f"no publisher for {missing[0]}" if missing else
                    f"{listeners}/{clock_listeners} plants hear the clock")
            raise RunError(f"swarm did not come up within {READY_TIMEOUT_S:.0f} s: {what}")
        executor.spin_once(timeout_sec=0.02)
    raise RunError("interrupted before the swarm came up")


def _drain(executor, recorder) -> None:
    """Spin until the recorder has heard nothing new for DRAIN_QUIET_S (at most DRAIN_MAX_S)."""
    end = time.monotonic() + DRAIN_MAX_S
    last_count, quiet_since = recorder.received, time.monotonic()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if recorder.received != last_count:
            last_count, quiet_since = recorder.received, time.monotonic()
        elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
            return
