"""``swarm run``: start a swarm from a topology file, record it, stop it, report from the bag.

The supervisor (this process) owns the simulation clock and the recorder; the robots' nodes run in
host processes (one for all by default, or one per node). Order of a run:

1. start the recorder and the clock (paused at t = 0), then the host process(es);
2. wait, bounded, until every host reports READY, every expected topic reaches the recorder and
   every plant hears the clock; a bringup running part of a swarm (``--robots``) then announces
   on ``/swarm/bringups`` once all its subscriptions, also to the other robots, are matched, and
   the one owning the clock starts it only when every other robot has been announced (bounded);
3. advance the clock until ``duration`` (paced by the wall clock, or in lockstep: each tick once
   every robot's controller has answered the last one); a SIGINT/SIGTERM ends the run early;
4. stop the clock (nothing new is published), drain the recorder, stop the hosts, close the bag;
5. compute the metrics from the bag alone and print them.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bringup_scripts.bags.writer import BagWriter
from bringup_scripts.bringup import announcements, formation, plan, topology_file
from bringup_scripts.bringup.drivers import DriverError, ExternalDrivers
from formation_core.topology import Topology
from swarm_ros import convert, dds, qos, shm, topics
from swarm_ros import tap as tap_module
from swarm_ros.tap import TapReader

READY_TIMEOUT_S = 30.0  # default wall time for the hosts to come up (and for a restarted one)
REJOIN_TICK_S = 1.0  # lockstep: a restarted robot not yet answering in full is waited this long a tick
STALL_TIMEOUT_S = 120.0  # lockstep: no tick for this long (wall) ends the run with an error
TEARDOWN_TIMEOUT_S = 30.0  # shutting down longer than this: say so, and exit
DUMP_WAIT_S = 0.5  # a hung process asked for its stacks (SIGUSR1) gets this long to write them
DRAIN_QUIET_S = 0.3
# lockstep with host taps: once the last tick is answered, what its hosts published in that turn
# has come with the answers (one write a turn); only DDS topics (/rosout, say) may still trail
TAPPED_DRAIN_QUIET_S = 0.05
DRAIN_MAX_S = 3.0
HOST_STOP_TIMEOUT_S = 5.0
CHECK_PERIOD_S = 0.02  # wall time between checks of the hosts and drivers while the clock runs
LOCKSTEP_TIMEOUT_S = 2.0  # wall time a robot may take to answer one tick before it is given up
FIRST_ANSWER_TIMEOUT_S = 30.0  # ... and, from the clock's start, to give its first answer
DRIVER_SETTLE_S = 1.0  # wall time between the drivers' last match and the first tick
PEERS_TIMEOUT_S = 30.0  # by default the clock waits this long for the other robots' bringups
ANNOUNCE_PERIOD_S = 1.0  # ... which repeat their announcement this often
EXTERNAL_IDLE_S = 5.0  # an external /clock silent this long (wall time) ends the run
EXTERNAL_START_S = 60.0  # ... and one that never starts
TOPOLOGY_COPY = "swarm_topology.yaml"
SLIP_SUFFIX = "/" + topics.SLIP_ESTIMATE  # the run's topology file, kept beside the bag's files


TAP_POLL_S = 0.001  # with host taps: the longest the supervisor waits before DDS gets a turn


class RunError(RuntimeError):
    """A run that could not start or finish; the message is one line."""


class RunOptionError(RunError):
    """A run asked for with a bad option (usage: the CLI exits 2, like for a bad topology)."""


@dataclass
class RunOptions:
    duration_s: float | None = None
    out_dir: Path = Path("runs")
    speed: float = 1.0
    process_per_node: bool = False
    robots_per_process: int = 0  # > 0: host the robots in groups of this many per process
    separate_sim: bool = False  # the plants in a process of their own (the simulated world)
    kills: tuple[tuple[str, float], ...] = ()  # (robot, simulated time): SIGKILL its process
    formations: tuple[tuple[str, float], ...] = ()  # (shape, simulated time): lockstep switches
    respawn_s: float | None = None  # restart a dead robot process after this long (simulated)
    quiet: bool = False
    domain_id: int | None = None
    run_name: str | None = None
    lockstep: bool = False
    speed_given: bool = False
    executor: str = "events"
    intra_process: bool = True  # a robot's links between its own nodes in-process (local_links)
    tap: bool = True  # hosts hand their messages to the recorder through a pipe (swarm_ros/tap.py)
    wait_for_hosts: bool = True  # False: run() returns once the bag is closed; RunResult.finish()
    #   then waits for the host processes to exit (the CLI writes its report meanwhile)
    robots: set[str] | None = None  # host only these robots (a swarm spread over processes)
    external_clock: bool = False  # follow a /clock published elsewhere (replay, another host)
    foxglove_port: int | None = None
    peers_timeout_s: float = PEERS_TIMEOUT_S  # with --robots: how long the clock waits for the rest
    ready_timeout_s: float = READY_TIMEOUT_S  # --ready-timeout: wall time for the hosts to come up


@dataclass
class RunResult:
    bag_dir: Path
    sim_time_s: float
    wall_time_s: float
    interrupted: bool
    messages: int
    tapped: int = 0  # of which through host taps (swarm_ros/tap.py)
    degraded: tuple[str, ...] = ()  # every give-up and crash of the run, as said on stderr
    finish: Callable[[], None] = field(default=lambda: None, repr=False, compare=False)


def _say(options: RunOptions, text: str) -> None:
    if not options.quiet:
        print(text, file=sys.stderr, flush=True)


def _warn(text: str) -> None:
    """A degraded run or a warning: said whatever ``--quiet`` says (it silences progress only)."""
    print(text, file=sys.stderr, flush=True)


def _diagnostic(name: str, robot: str, text: str, stamp_ns: int,
                values: dict[str, str]) -> bytes:
    """One WARN DiagnosticStatus in a DiagnosticArray stamped ``stamp_ns``, serialized (CDR)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    array = DiagnosticArray()
    array.header.stamp.sec, array.header.stamp.nanosec = divmod(stamp_ns, convert.NS_PER_S)
    array.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name=name, message=text,
                                     hardware_id=robot,
                                     values=[KeyValue(key=k, value=v) for k, v in values.items()])]
    return serialize_message(array)


def _stacks_on_sigusr1() -> None:
    """SIGUSR1 writes this process's Python stacks to stderr (a hung run can be asked where it
    is: ``kill -USR1 PID``; the tests do it before they kill a run that timed out)."""
    import faulthandler

    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)


def run(topology_path: str, options: RunOptions) -> RunResult:
    """Run a topology (or the ``options.robots`` part of it) and record it; see the module doc."""
    topology = topology_file.load(topology_path)
    duration_s = options.duration_s if options.duration_s is not None else topology.duration_s
    if not duration_s > 0:
        raise RunOptionError(f"--duration must be > 0, got {duration_s}")
    if not options.speed > 0:
        raise RunOptionError(f"--speed must be > 0, got {options.speed}")
    if options.robots is not None:
        unknown = sorted(options.robots - {r.name for r in topology.robots})
        if unknown:
            raise RunOptionError(f"--robots: {unknown[0]!r} is not a robot of {topology.name} "
                                 f"(robots: {', '.join(r.name for r in topology.robots)})")
    names = {r.name for r in topology.robots}
    for robot, at in options.kills:
        if robot not in names:
            raise RunOptionError(f"--kill {robot}@{at:g}: no robot {robot!r} in {topology.name}")
        if options.robots is not None and robot not in options.robots:
            raise RunOptionError(f"--kill {robot}@{at:g}: {robot} is not hosted here (--robots)")
    if options.formations and not options.lockstep:
        raise RunOptionError("--formation SHAPE@T needs --lockstep (the clock holds while the "
                             "followers switch); on a free-running swarm use `swarm formation SHAPE`")
    for shape, at in options.formations:
        try:
            formation.shape_offsets(topology, shape)
        except formation.FormationError as exc:
            raise RunOptionError(f"--formation {shape}@{at:g}: {exc}") from None
        if not at >= 0:
            raise RunOptionError(f"--formation {shape}@{at:g}: the time must be >= 0 s")
    if options.kills or options.respawn_s is not None:
        # a robot's software must be a process of its own, apart from the plants it drives
        options.separate_sim = True
        options.robots_per_process = options.robots_per_process or 1
    if options.respawn_s is not None and not options.respawn_s >= 0:
        raise RunOptionError(f"--respawn must be >= 0 s, got {options.respawn_s}")
    if options.robots_per_process < 0:
        raise RunOptionError(f"--robots-per-process must be >= 1, got {options.robots_per_process}")
    if not options.ready_timeout_s > 0:
        raise RunOptionError(f"--ready-timeout must be > 0 s, got {options.ready_timeout_s}")
    if not options.peers_timeout_s >= 0:
        raise RunOptionError(f"--peers-timeout must be >= 0 s, got {options.peers_timeout_s}")
    if options.lockstep and options.external_clock:
        raise RunOptionError("--lockstep needs the supervisor's own clock, not --external-clock")
    supervisor = _Supervisor(topology, topology_file.resolve(topology_path), duration_s, options)
    return supervisor.run()


class _Supervisor:
    """Clock, recorder and host processes of one run."""

    def __init__(self, topology: Topology, path: Path, duration_s: float,
                 options: RunOptions) -> None:
        self.topology, self.path, self.options = topology, path, options
        self.duration_ns = int(round(duration_s * convert.NS_PER_S))
        stamp = _dt.datetime.now().strftime("%Y%m%d_%H%M%S")
        self.bag_dir = Path(options.out_dir) / (options.run_name or f"{topology.name}_{stamp}")
        self.robots = options.robots
        self.launches = plan.plan_nodes(topology, self.robots)
        # subscribe to every topic of the swarm from the start (also those of robots hosted
        # elsewhere), but wait only for ours (and for the clock only when it is ours)
        self.expected = plan.recorded_topics(topology)
        self.optional = set(self.expected) - set(plan.recorded_topics(
            topology, self.robots, with_clock=not options.external_clock))
        hosted = [r.name for r in topology.robots if self.robots is None or r.name in self.robots]
        # lockstep waits for every controller of the swarm, also those hosted by other bringups
        # (a swarm spread over hosts runs in lockstep on the clock's host); one that does not
        # answer within LOCKSTEP_TIMEOUT_S is no longer waited for until it answers again
        # (and for every safety filter: the filtered command is what reaches the plant)
        self.barrier = _Barrier([topics.qualified(r.name, topics.SLIP_ESTIMATE)
                                 for r in topology.robots]
                                + [topics.qualified(name, topics.SAFETY)
                                   for name in plan.filtered_robots(topology)],
                                options.ready_timeout_s)
        self.progress = _Progress(topology, hosted)
        wall_rate = 0.0 if options.lockstep or options.external_clock else \
            topology.rate_hz * options.speed
        self.drivers = ExternalDrivers(topology, self.robots, wall_rate,
                                       lambda text: _say(options, text))
        self.stop = threading.Event()
        self.now_ns = 0  # simulated time: our clock's, or the last external /clock
        self.clock_seen = False
        self._clock_started_wall = 0.0
        self._last_clock_wall = 0.0
        self.clock: Any = None
        self.hooks: list[Callable[[str, bytes], None]] = []  # more readers of every message
        self.closers: list[Callable[[], None]] = []
        self._killed: set[tuple[str, float]] = set()
        self._hosts: list[_Host] = []  # the hosts of the run, as _loop restarts them
        self._restarting: list[_Host] = []  # lockstep holds the clock until these are READY
        #  (for --ready-timeout at most each: see _settle_restarts)
        self._last_slip: dict[str, bytes] = {}  # latest slip_estimate of each robot (raw)
        self._recorder: Any = None
        # --formation: (due tick, shape, its Switch once the run's node exists), in time order
        self._switches: list[tuple[int, str, Any]] = []
        self._switch_wait = 0.0  # wall time the first due switch began to wait
        self.degraded: list[str] = []  # what _degrade said: the run's give-ups and crashes
        self.bringups: _Bringups | None = None  # with --robots: the other bringups of the swarm
        # our hosts' messages reach the recorder through pipes (swarm_ros/tap.py), except in runs
        # that kill or restart hosts, or share the swarm with other bringups, whose handshakes
        # count the recorder's DDS readers: there the recorder hears everything over DDS
        self.tapping = (options.tap and not options.kills and options.respawn_s is None
                        and self.robots is None)
        self._tap_sink: Callable[[list[tuple[str, str, bytes]]], None] | None = None  # hosts' taps

    # -- main sequence -----------------------------------------------------------------------

    def run(self) -> RunResult:
        options = self.options
        dds.configure(options.domain_id)
        self._remove_stale_segments()
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor

        from bringup_scripts.bags.recorder import Recorder, drain
        from sim_robot.clock import SimClock

        previous = {s: signal.signal(s, lambda *_: self.stop.set())
                    for s in (signal.SIGINT, signal.SIGTERM)}
        _stacks_on_sigusr1()
        nodes: list[Any] = []
        writer = BagWriter(self.bag_dir)
        # the bag describes itself: remapped topics (external drivers) are found through this copy
        (self.bag_dir / TOPOLOGY_COPY).write_bytes(self.path.read_bytes())
        wall_start = time.monotonic()
        hosts: list[_Host] = []
        context: Any = None
        executor: Any = None
        recorder = None
        deferred = False  # the hosts are waited for by RunResult.finish
        try:
            context = Context()
            rclpy.init(context=context,
                       signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
            executor = (EventsExecutor(context=context) if options.executor == "events"
                        else SingleThreadedExecutor(context=context))
            if not options.external_clock:
                # One /clock tick per control period: the plants publish odometry on the tick and
                # the controllers answer before the next one, so commands apply with no delay.
                step_ns = int(round(convert.NS_PER_S / self.topology.rate_hz))
                pace = (options.speed if (options.speed_given or not options.lockstep)
                        else math.inf)
                self.clock = SimClock(step_ns, pace, lockstep=options.lockstep, qos=qos.DEFAULT,
                                      context=context)
                nodes.append(self.clock)
            recorder = Recorder(writer, self.expected, log_time_ns=lambda: self.now_ns,
                                on_message=self._on_message, context=context)
            nodes.append(recorder)
            self._recorder = recorder
            if self.tapping:
                executor = _TappedExecutor(executor, recorder.record_tapped)
                self._tap_sink = executor.deliver
            nodes.extend(self._extra_nodes(context))
            if options.formations:
                switcher = rclpy.create_node(f"swarm_formation_{os.getpid()}", context=context)
                nodes.append(switcher)
                self._switches = sorted(
                    (int(round(at * convert.NS_PER_S)), shape, formation.Switch(
                        switcher, formation.shape_offsets(self.topology, shape)))
                    for shape, at in options.formations)
            if self.robots is not None:
                self.bringups = _Bringups(self.topology.name, self.bag_dir.name,
                                          sorted(self.robots), context)
                nodes.append(self.bringups.node)
            for node in nodes:
                executor.add_node(node)
            # the hosts start once our recorder and clock exist, so that their writers and
            # subscriptions find ours as they come up. Started first (tried: 0.2 s sooner), a CI
            # run's bag lacked the leader's answer to t = 0 in the two-driver test: the recorder
            # waits for its side of each match only, not for the writer to know its reader.
            hosts = self._start_hosts()
            _say(options, f"swarm: {self.topology.name}: {len(self.launches)} nodes in "
                          f"{len(hosts)} process(es), recording to {self.bag_dir}"
                          + (" (external clock)" if options.external_clock else "")
                          + (" (lockstep)" if options.lockstep else ""))
            self._wait_ready(executor, hosts, recorder)
            self._wait_for_other_bringups(executor, hosts, recorder)
            recorder.take_over({t: kind for host in hosts for t, kind in host.tapped.items()})
            recorder.register_expected()
            if self.clock is not None and self.drivers.watches:
                self._settle_drivers(executor)
            if self.clock is not None:
                self.clock.start()
            else:
                _say(options, "swarm: ready, waiting for the external /clock")
            self.drivers.clock_started()
            self._loop(executor, hosts, recorder)
            if self.clock is not None:
                self.clock.stop()
            if self.tapping and options.lockstep and self.clock is not None:
                self._await_last_answers(executor)
                drain(executor, recorder, TAPPED_DRAIN_QUIET_S, DRAIN_MAX_S)
            else:
                drain(executor, recorder, DRAIN_QUIET_S, DRAIN_MAX_S)
            for host in hosts:
                if host.tap_reader is not None and host.tap_reader.error:
                    _warn(f"swarm: warning: {host.name}: {host.tap_reader.error}; what it "
                          "published after that is not in the bag")
            result = RunResult(self.bag_dir, self.now_ns / convert.NS_PER_S,
                               time.monotonic() - wall_start, self.stop.is_set(),
                               recorder.received, recorder.tapped_received,
                               tuple(self.degraded))
            if not options.wait_for_hosts:
                result.finish = lambda: self._reap(hosts)
                deferred = True
            return result
        except DriverError as exc:
            raise RunError(str(exc)) from None
        finally:
            # the hosts shut down (their nodes, their DDS participant) while we close the bag and
            # our own nodes; then we wait for them. The drain is over: nothing they could still
            # send would be recorded.
            watchdog = _TeardownWatchdog(self.bag_dir)
            for host in hosts:
                host.interrupt()
            writer.close()
            watchdog.bag_closed = True
            if executor is not None:
                executor.shutdown()
            for node in nodes:
                node.destroy_node()
            for close in self.closers:
                close()
            if context is not None:
                rclpy.try_shutdown(context=context)
            watchdog.cancel()  # each host's stop is bounded on its own
            if not deferred:
                self._reap(hosts)
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _reap(self, hosts: list[_Host]) -> None:
        """Wait for the hosts to exit (each bounded), then free what killed ones left behind."""
        for host in hosts:
            host.stop()
        self._remove_stale_segments()  # a host killed by --kill, or on a timeout

    def _await_last_answers(self, executor: Any) -> None:
        """Lockstep with taps: spin until the last tick is answered (at most DRAIN_MAX_S)."""
        end = time.monotonic() + DRAIN_MAX_S
        while not self.barrier.answered(self.now_ns) and time.monotonic() < end \
                and not self.stop.is_set():
            executor.spin_once(timeout_sec=0.01)

    def _remove_stale_segments(self) -> None:
        """Free the shared memory that killed DDS processes left (swarm_ros/shm.py)."""
        removed = shm.remove_stale_segments()
        if removed:
            _say(self.options, f"swarm: {removed.describe()}")

    def _settle_drivers(self, executor: Any) -> None:
        """Every reader of an external driver's odometry has matched its writer; give the
        driver's own participant DRIVER_SETTLE_S to learn of those readers too (the other half
        of each match). A driver steps once per /clock tick and does not answer a repeated one,
        so its odometry of t = 0 sent before that would be lost for good, and lockstep would
        wait FIRST_ANSWER_TIMEOUT_S for an answer to it (seen once in CI: a driven leader's
        first answer at t = 0.02 s). A bound on a race that cannot be observed from here."""
        end = time.monotonic() + DRIVER_SETTLE_S
        while time.monotonic() < end and not self.stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    def _extra_nodes(self, context: Any) -> list[Any]:
        """Nodes beyond clock and recorder: with ``--foxglove``, the marker publisher, and the
        Foxglove WebSocket server fed from the recorder's hot path (raw CDR, no decoding)."""
        if self.options.foxglove_port is None:
            return []
        from bringup_scripts.bringup.live_view import FoxgloveBridge, LiveView, bridge_topics

        bridge = FoxgloveBridge(port=self.options.foxglove_port)
        self.closers.append(bridge.close)
        bridge.add_topics(bridge_topics(self.topology))
        self.hooks.append(lambda topic, data: bridge.forward(topic, data, self.now_ns))
        _say(self.options, f"swarm: Foxglove live view on {bridge.url} (open it in Foxglove, "
                           f"layout: docs/foxglove_layout.json)")
        return [LiveView(self.topology, context=context)]

    def _start_hosts(self) -> list[_Host]:
        options = self.options
        base = [str(self.path), "--executor", options.executor]
        if not options.intra_process:
            base.append("--no-intra-process")
        if options.external_clock:
            base.append("--external-clock")
        hosted = [r.name for r in self.topology.robots
                  if self.robots is None or r.name in self.robots]
        mine = [] if self.robots is None else ["--robots", ",".join(hosted)]
        if self.robots is not None:  # other bringups run the rest of the swarm
            base += ["--bringup-robots", ",".join(hosted)]
        if options.process_per_node:
            commands = [[*base, *mine, "--node-index", str(k)] for k in range(len(self.launches))]
        elif options.robots_per_process > 0:
            k = options.robots_per_process
            kinds = ["--kinds", "controllers"] if options.separate_sim else []
            commands = [[*base, "--robots", ",".join(hosted[i:i + k]), *kinds]
                        for i in range(0, len(hosted), k)]
            if options.separate_sim:
                commands.insert(0, [*base, *mine, "--kinds", "sims"])
        else:
            commands = [[*base, *mine]]
        return [_Host(args, self.bag_dir, tap=self._tap_sink) for args in commands]

    def _check_hosts(self, hosts: list[_Host]) -> None:
        """A dead host ends the run, except a robot's own software process (``--kill``, or a
        crash with ``--robots-per-process``): the rest of the swarm runs on without it, and with
        ``--respawn`` it is started again."""
        options = self.options
        for k, host in enumerate(hosts):
            code = host.proc.poll()
            if code is None:
                continue
            alone = host.robots and "sims" not in host.args and len(hosts) > 1 and \
                (options.robots_per_process > 0 or options.process_per_node)
            if not alone:
                host.check()  # raises
            if not host.reported:
                host.reported = True
                crashed = host.died_ns is None  # not killed by us (--kill)
                if crashed:
                    host.died_ns = self.now_ns
                    self.barrier.drop(self._answer_topics(host.robots))  # lockstep runs on
                t_s = host.died_ns / convert.NS_PER_S
                text = (f"swarm: {host.name} ({', '.join(host.robots)}) exited with code {code} at "
                        f"t = {t_s:.2f} s: the swarm runs on without it"
                        + ("" if options.respawn_s is None else
                           f", restarting it in {options.respawn_s:g} s"))
                if not crashed:
                    _say(options, text)  # asked for with --kill
                else:
                    self._degrade(topics.HOST_STATUS, ",".join(host.robots), text,
                                  {"host": host.name, "exit_code": str(code), "t_s": f"{t_s:.9g}"})
            if options.respawn_s is not None and not options.lockstep and \
                    self.now_ns - (host.died_ns or 0) >= options.respawn_s * convert.NS_PER_S:
                self._restart(hosts, k, self.now_ns)

    def _restart(self, hosts: list[_Host], k: int, at_ns: int) -> None:
        host = hosts[k]
        host.stop()  # closes its log
        # the restarted host's writers wait for the readers the rest of the run has of them
        # (the other hosts' nodes and our recorder): otherwise its first commands could go to
        # a plant whose reader does not know the new writer yet (seen: 2.6 m off its slot)
        prefixes = tuple(f"/{r}/" for r in host.robots)
        readers = {t: n for t, n in self._readers([h for h in hosts if h is not host]).items()
                   if t.startswith(prefixes)}
        hosts[k] = _Host([*self._restored(host), "--expect-readers", json.dumps(readers)],
                         self.bag_dir, restart=host.restarts + 1)
        self._restarting.append(hosts[k])
        _say(self.options, f"swarm: restarted {host.name} at t = {at_ns / convert.NS_PER_S:.2f} s")

    def _readers(self, hosts: list[_Host]) -> dict[str, int]:
        """How many subscriptions of each topic the run has: our recorder's and ``hosts``'
        (as each said in its MATCHED line)."""
        readers = dict.fromkeys(self.expected, 1)  # our recorder's
        for host in hosts:
            for topic, count in host.readers.items():
                readers[topic] = readers.get(topic, 0) + count
        return readers

    def _answer_topics(self, robots: list[str]) -> list[str]:
        """The topics lockstep waits for from these robots (the safety filter's, if they have one)."""
        return [t for r in robots for name in (topics.SLIP_ESTIMATE, topics.SAFETY)
                if (t := topics.qualified(r, name)) in self.barrier.answers]

    def _advance(self) -> None:
        """Lockstep: publish the next tick. A ``--kill`` and a ``--respawn`` due at that tick
        happen first, so that a rerun kills and restarts at the same ticks: the killed robot's
        last answer is the tick before, and the restarted one starts at its tick (the clock
        waits for it to come up, then for its first full answer, see _settle_restarts)."""
        next_ns = self.now_ns + self.clock.step_ns
        if self._switches and not self._switched(next_ns):
            return  # _loop comes back while the followers answer
        if self.options.kills or self.options.respawn_s is not None:
            self._apply_faults(next_ns)
        if self._restarting:
            return  # _loop advances once they are READY
        self.clock.advance()
        self.now_ns = self.clock.now_ns

    def _switched(self, next_ns: int) -> bool:
        """Lockstep ``--formation``: whether every switch due by the tick ``next_ns`` has been
        taken by every follower. The clock holds meanwhile: the switch lands exactly at its
        tick, whatever the machine's load (bounded by formation.SERVICE_TIMEOUT_S)."""
        while self._switches and self._switches[0][0] <= next_ns:
            at_ns, shape, switch = self._switches[0]
            what = f"--formation {shape}@{at_ns / convert.NS_PER_S:g}"
            if not self._switch_wait:
                self._switch_wait = time.monotonic()
            late = time.monotonic() - self._switch_wait > formation.SERVICE_TIMEOUT_S
            if not switch.sent:
                missing = switch.missing()
                if missing and late:
                    raise RunError(f"{what}: follower {missing[0]} has no parameter service "
                                   f"within {formation.SERVICE_TIMEOUT_S:g} s")
                if not missing:
                    switch.send()
                return False
            if not switch.answered():
                if late:
                    raise RunError(f"{what}: the followers did not answer within "
                                   f"{formation.SERVICE_TIMEOUT_S:g} s")
                return False
            refused = {n: r for n, r in switch.results().items() if r != "ok"}
            if refused:
                name, reason = next(iter(refused.items()))
                raise RunError(f"{what}: {name} refused it: {reason}")
            _say(self.options, f"swarm: formation {shape} from t = "
                               f"{next_ns / convert.NS_PER_S:.2f} s, taken by every follower")
            self._switches.pop(0)
            self._switch_wait = 0.0
        return True

    def _apply_faults(self, next_ns: int) -> None:
        self._apply_kills(self._hosts, next_ns)
        respawn_ns = None if self.options.respawn_s is None else \
            int(round(self.options.respawn_s * convert.NS_PER_S))
        for k, host in enumerate(self._hosts):
            if respawn_ns is not None and host.died_ns is not None and \
                    host.proc.poll() is not None and next_ns - host.died_ns >= respawn_ns:
                self._restart(self._hosts, k, next_ns)

    def _settle_restarts(self, now: float) -> None:
        """Forget the restarted hosts that are READY or dead; one that has not come up within
        --ready-timeout is asked for its stacks (into its log), killed, and the swarm runs on
        without it (restarted again after ``--respawn``, like any dead robot process): lockstep
        holds the clock for a restart, but not for ever (a participant created after a SIGKILL
        in the same shared memory can hang in Fast DDS)."""
        waiting = []
        for host in self._restarting:
            if host.ready.is_set() and self.options.lockstep:
                # the clock waits (REJOIN_TICK_S a tick) until it answers in full: its
                # followers' leader estimates too, which need their neighbours' writers to know
                # the new readers (seen: 13 s of simulated time in safe mode without this)
                extra = [topics.qualified(r.name, topics.LEADER_ESTIMATE)
                         for r in self.topology.followers if r.name in host.robots]
                self.barrier.rejoin(host.name, self._answer_topics(host.robots) + extra,
                                    self.now_ns + self.clock.step_ns,
                                    now + self.options.ready_timeout_s,
                                    {t: _has_estimate for t in extra})
            if host.ready.is_set() or host.proc.poll() is not None:
                continue
            if now - host.started_wall <= self.options.ready_timeout_s:
                waiting.append(host)
                continue
            host.dump_stacks()
            host.proc.kill()
            _warn(f"swarm: restarted {host.name} did not come up within "
                  f"{self.options.ready_timeout_s:.0f} s (its stacks: {host.log_path}): killed "
                  "it, the swarm runs on without it")
        self._restarting = waiting

    def _stall_message(self, stalled_s: float) -> str:
        waiting = self.barrier.waiting(self.now_ns)
        return (f"lockstep stalled at t = {self.now_ns / convert.NS_PER_S:.2f} s: no tick for "
                f"{stalled_s:.0f} s" + (f" (waiting for {', '.join(waiting)})" if waiting else "")
                + (f" (restarting {', '.join(h.name for h in self._restarting)})"
                   if self._restarting else ""))

    def _restored(self, host: _Host) -> list[str]:
        """The dead host's arguments, with each robot's last slip estimate as its initial one:
        what it had learned survives the crash (a real robot would persist it the same way)."""
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.serialization import deserialize_message

        dropped = ("--param", "--expect-readers")  # set again, for this restart
        args = [a for k, a in enumerate(host.args)
                if a not in dropped and (k == 0 or host.args[k - 1] not in dropped)]
        for robot in host.robots:
            raw = self._last_slip.get(topics.qualified(robot, topics.SLIP_ESTIMATE))
            if raw is not None:
                mu = deserialize_message(raw, Vector3Stamped).vector
                args += ["--param", f"{robot}:initial_slip_estimate={(mu.x + mu.y) / 2:.6f}"]
        return args

    def _apply_kills(self, hosts: list[_Host], at_ns: int) -> None:
        """SIGKILL the processes of the robots whose ``--kill`` time is ``at_ns`` or earlier;
        lockstep no longer waits for their answers (it knows they are gone)."""
        for robot, at in self.options.kills:
            key = (robot, at)
            if key in self._killed or at_ns < at * convert.NS_PER_S:
                continue
            self._killed.add(key)
            for host in hosts:
                if robot in host.robots and "sims" not in host.args and host.proc.poll() is None:
                    host.proc.kill()
                    host.proc.wait()
                    host.died_ns = at_ns
                    # the robots that hear its estimates wait, at the tick after, for the one it
                    # would have sent at this one (their observers wait for every source of the
                    # tick before until the next tick): lockstep does not wait for them at that
                    # tick, rather than giving them up after LOCKSTEP_TIMEOUT_S
                    leader = self.topology.leader.name
                    listeners = sorted({i for j, i in self.topology.edges
                                        if j in host.robots and j != leader})
                    self.barrier.drop(self._answer_topics(host.robots))
                    if self.options.lockstep:
                        self.barrier.excuse(self._answer_topics(listeners),
                                            at_ns + self.clock.step_ns)
                    _say(self.options, f"swarm: killed {host.name} (SIGKILL) at t = "
                                       f"{at_ns / convert.NS_PER_S:.2f} s (--kill {robot}@{at:g})")

    def _wait_ready(self, executor: Any, hosts: list[_Host], recorder: Any) -> None:
        # each host hears /clock through its one clock hub (swarm_ros/ticks.py), which drives the
        # time and the tick handlers of all its nodes; our recorder records it too (a tick
        # published before a hub matched it would be lost: no plant of that host would move)
        listeners = len(hosts) + int(topics.CLOCK in self.expected)
        options = self.options
        since = time.monotonic()
        deadline = since + options.ready_timeout_s
        external = self.drivers.odometry_topics
        told = False
        while not self.stop.is_set():
            for host in hosts:
                host.check()
            missing = [t for t in recorder.unmatched() if t not in self.optional | external]
            heard = self.clock.clock_subscribers() if self.clock is not None else listeners
            drivers = self.drivers.pending(recorder, since)
            if drivers and not told:
                told = True
                _say(options, f"swarm: waiting for the external driver(s) of {', '.join(drivers)}")
            if drivers:
                deadline = max(deadline, time.monotonic() + 1.0)  # their own time-out applies
            if all(h.ready.is_set() for h in hosts) and not missing and heard >= listeners \
                    and not drivers:
                return
            if time.monotonic() > deadline:
                waiting = [h.name for h in hosts if not h.ready.is_set()]
                what = (f"hosts {waiting} not ready" if waiting else
                        f"no publisher for {missing[0]}" if missing else
                        f"{heard}/{listeners} subscriptions hear the clock")
                raise RunError(f"swarm did not come up within {options.ready_timeout_s:.0f} s "
                               f"(--ready-timeout): {what}")
            executor.spin_once(timeout_sec=0.02)
        raise RunError("interrupted before the swarm came up")

    def _announce_when_matched(self, hosts: list[_Host], recorder: Any) -> None:
        """Announce our robots on /swarm/bringups once every host hears all its inputs (also
        those of robots hosted elsewhere) and the recorder hears every topic of the swarm; then
        again every ANNOUNCE_PERIOD_S (see :class:`_Bringups`)."""
        if self.bringups is None:
            return
        served = all(h.served.is_set() for h in hosts)
        if self.bringups.announced and served == self.bringups.served:
            if self.now_ns == 0:  # until the clock runs (see _Bringups)
                self.bringups.repeat()
        elif all(h.matched.is_set() for h in hosts) and not recorder.unmatched():
            first = not self.bringups.announced
            self.bringups.announce(self._readers(hosts), served)
            if first:
                _say(self.options, f"swarm: every topic of the swarm is matched: announced "
                                   f"{', '.join(self.bringups.own)} on {topics.BRINGUPS}")

    def _wait_for_other_bringups(self, executor: Any, hosts: list[_Host], recorder: Any) -> None:
        """With our own clock and only some robots: start the clock once the other robots'
        bringups have announced that they hear ours and are heard by ours (SERVED), and our
        hosts are too. A tick sent before would reach followers that cannot hear the leader yet,
        or would not reach them: in lockstep the clock would run on their zero estimates.
        Bounded: after PEERS_TIMEOUT_S the run starts without them."""
        if self.bringups is None or self.clock is None:
            return
        others = [r.name for r in self.topology.robots if r.name not in self.bringups.own]
        if not others:
            return
        options = self.options
        timeout = options.peers_timeout_s
        deadline = time.monotonic() + timeout
        told = False
        while not self.stop.is_set():
            for host in hosts:
                host.check()
            self._announce_when_matched(hosts, recorder)
            waiting = [r for r in others if r not in self.bringups.served_robots()]
            unmatched = recorder.unmatched()
            deaf = [h.name for h in hosts if not h.served.is_set()]
            if not waiting and not unmatched and not deaf:
                if told:
                    _say(options, "swarm: the other bringups are ready")
                return
            if not told:
                told = True
                _say(options, f"swarm: waiting up to {timeout:g} s for the bringups of "
                              f"{', '.join(waiting or others)} ({topics.BRINGUPS})")
            if time.monotonic() > deadline:
                what = (f"no bringup announced {', '.join(waiting)} as ready" if waiting else
                        f"no publisher for {unmatched[0]}" if unmatched else
                        f"{deaf[0]} does not hear all its inputs or is not heard by all its "
                        "readers")
                _warn(f"swarm: {what} within {timeout:g} s: starting the clock "
                      "without them" + (", and not waiting for their answers"
                                        if waiting and options.lockstep else ""))
                # lockstep does not wait for robots nobody announced (until they answer)
                self.barrier.drop(self._answer_topics(waiting))
                return
            executor.spin_once(timeout_sec=0.02)

    def _loop(self, executor: Any, hosts: list[_Host], recorder: Any) -> None:
        options = self.options
        started = time.monotonic()
        next_report = started + 1.0
        if self.clock is None:
            next_report = math.inf
        last_progress_wall = last_tick_wall = next_check = started
        last_tick_ns = self.now_ns
        self._hosts = hosts
        while self.now_ns < self.duration_ns and not self.stop.is_set():
            before = self.now_ns
            executor.spin_once(timeout_sec=0.01 if options.lockstep else 0.05)
            now = time.monotonic()
            if self.now_ns != before:
                last_progress_wall = now
            elif options.lockstep and self.barrier.answered(self.now_ns) and \
                    self.clock.may_advance() and not self._restarting:
                self._advance()  # the speed cap held it back, the run just started, or a restart
            elif options.lockstep and self.barrier.rejoining and \
                    now - last_progress_wall > REJOIN_TICK_S and not self._restarting and \
                    self.barrier.answered(self.now_ns, rejoining=False) and \
                    self.clock.may_advance():
                # a restarted robot's inputs of this tick went to writers that did not know its
                # new readers yet: the next tick may reach it
                self._advance()
                last_progress_wall = now
            elif options.lockstep and now - last_progress_wall > LOCKSTEP_TIMEOUT_S:
                if now - last_tick_wall > STALL_TIMEOUT_S:
                    raise RunError(self._stall_message(now - last_tick_wall))
                # a controller that has not answered yet is waited for longer: its inputs may
                # still be matching (an external driver's odometry discovered by the supervisor
                # but not yet by the controller); without it the clock would run on without it
                first = now - started <= FIRST_ANSWER_TIMEOUT_S
                if first and self.barrier.silent():
                    # a host (here or on another machine) whose clock subscription matched just
                    # after the tick went out lost it: its plants never moved; send it again
                    self.clock.repeat()
                for topic in self.barrier.give_up(self.now_ns, keep_silent=first):
                    t_s = self.now_ns / convert.NS_PER_S
                    self._degrade(topics.LOCKSTEP_STATUS, topic.split("/")[1],
                                  f"swarm: {topic} did not answer t = {t_s:.2f} s within "
                                  f"{LOCKSTEP_TIMEOUT_S:.0f} s: no longer waited for",
                                  {"topic": topic, "t_s": f"{t_s:.9g}"})
                last_progress_wall = now
            elif options.external_clock and now - max(self._last_clock_wall, started) > (
                    EXTERNAL_IDLE_S if self.clock_seen else EXTERNAL_START_S):
                what = "stopped" if self.clock_seen else "never started"
                _warn(f"swarm: the external /clock {what} for "
                      f"{now - max(self._last_clock_wall, started):.0f} s: ending the run "
                      f"at t = {self.now_ns / convert.NS_PER_S:.2f} s")
                break
            if self.now_ns != last_tick_ns:  # a tick, heard in a callback or advanced above
                last_tick_ns, last_tick_wall = self.now_ns, now
            if not options.lockstep:
                self._apply_kills(hosts, self.now_ns)
            if now >= next_check:  # process checks at 50 Hz of wall time, not once per message
                next_check = now + CHECK_PERIOD_S
                self._check_hosts(hosts)
                self._settle_restarts(now)
                for text in self.barrier.rejoined(now):
                    _say(options, f"swarm: {text}")
                self.drivers.check_running(now)
                self._announce_when_matched(hosts, recorder)
            if next_report == math.inf and self.clock_seen:  # an external clock just started
                started, next_report = self._clock_started_wall, now + 1.0
            if now >= next_report:
                next_report += 1.0
                sim_s = self.now_ns / convert.NS_PER_S
                rtf = sim_s / max(now - started, 1e-9)
                _say(options, f"  t = {sim_s:6.1f} s / {self.duration_ns / convert.NS_PER_S:.0f} s"
                              f"   real-time factor {rtf:4.2f}   {recorder.received} msgs"
                              f"{self.progress.describe()}")

    def _degrade(self, name: str, robot: str, text: str, values: dict[str, str]) -> None:
        """Say what degraded (whatever ``--quiet`` says), keep it for the run's result, and write
        it into the bag as a WARN on /diagnostics at the current simulated time."""
        _warn(text)
        self.degraded.append(text)
        if self._recorder is not None:
            self._recorder.record_own(topics.DIAGNOSTICS, topics.DIAGNOSTICS_TYPE,
                                      _diagnostic(name, robot, text, self.now_ns, values))

    # -- message hook (the recorder's hot path) --------------------------------------------------

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.clock is None:
            stamp = convert.raw_stamp_ns(data) if topic == topics.CLOCK else None
            if stamp is not None:
                self.now_ns = max(self.now_ns, stamp)
                self._last_clock_wall = time.monotonic()
                if not self.clock_seen:
                    self.clock_seen = True
                    self._clock_started_wall = self._last_clock_wall
        else:
            self.now_ns = self.clock.now_ns
        self.progress.heard(topic, data)
        if topic.endswith(SLIP_SUFFIX):
            self._last_slip[topic] = data
        if topic in self.drivers.watches:
            from nav_msgs.msg import Odometry
            from rclpy.serialization import deserialize_message

            self.drivers.heard(topic, deserialize_message(data, Odometry))
        for hook in self.hooks:
            hook(topic, data)
        # lockstep: the answer that completes a tick releases the next one at once
        if self.barrier.heard(topic, data) and self.options.lockstep \
                and self.now_ns < self.duration_ns and not self.stop.is_set() \
                and self.barrier.answered(self.now_ns) and self.clock.may_advance() \
                and not self._restarting:
            self._advance()


def _has_estimate(data: bytes) -> bool:
    """Whether a raw leader_estimate holds an estimate (not the "none at this tick" marker)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    try:
        return not convert.is_no_estimate(deserialize_message(data, JointState))
    except Exception:  # noqa: BLE001 - a message we cannot read is no estimate
        return False


class _TeardownWatchdog:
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
        # own thread writes the stacks and exits (code 1) without needing the interpreter
        self._backstop = self.stacks.with_suffix(".backstop.txt").open("w")
        faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S + 5.0, file=self._backstop,
                                          exit=True)

    def cancel(self) -> None:
        import faulthandler

        self._timer.cancel()
        faulthandler.cancel_dump_traceback_later()
        self._backstop.close()
        Path(self._backstop.name).unlink(missing_ok=True)  # it fired only if we never got here

    def _fire(self) -> None:
        import faulthandler

        stacks = self.stacks
        with contextlib.suppress(OSError), stacks.open("w") as out:
            faulthandler.dump_traceback(out, all_threads=True)
        print(f"swarm: error: shutting down took more than {TEARDOWN_TIMEOUT_S:g} s "
              f"({'the bag is closed' if self.bag_closed else 'the bag may be incomplete'}; "
              f"stacks in {stacks}): exiting", file=sys.stderr, flush=True)
        os._exit(3)


class _Progress:
    """The current pooled formation error for the progress line (latest raw messages, decoded
    once a second)."""

    def __init__(self, topology: Topology, hosted: list[str]) -> None:
        self.leader = topology.leader.name
        self.followers = [r.name for r in topology.followers if r.name in hosted]
        self._odom = {r.name: r.topic(topics.ODOM) for r in topology.robots}
        self._latest: dict[str, bytes] = {}
        self._watch = {self._odom[self.leader]} | {self._odom[f] for f in self.followers} | {
            topics.qualified(f, topics.FORMATION_OFFSET) for f in self.followers}

    def heard(self, topic: str, data: bytes) -> None:
        if topic in self._watch:
            self._latest[topic] = data

    def describe(self) -> str:
        from geometry_msgs.msg import Vector3Stamped
        from nav_msgs.msg import Odometry
        from rclpy.serialization import deserialize_message

        lead = self._latest.get(self._odom[self.leader])
        if lead is None or not self.followers:
            return ""
        p0 = deserialize_message(lead, Odometry).pose.pose.position
        errors = []
        for f in self.followers:
            odom = self._latest.get(self._odom[f])
            off = self._latest.get(topics.qualified(f, topics.FORMATION_OFFSET))
            if odom is None or off is None:
                continue
            p = deserialize_message(odom, Odometry).pose.pose.position
            d = deserialize_message(off, Vector3Stamped).vector
            errors.append(math.hypot(p0.x + d.x - p.x, p0.y + d.y - p.y))
        if not errors:
            return ""
        return f"   formation error {math.sqrt(sum(e * e for e in errors) / len(errors)):.3f} m"


class _Barrier:
    """Lockstep bookkeeping: the latest stamp each controller has answered (``slip_estimate`` is
    published, stamped with the odometry's time, on every answer)."""

    def __init__(self, answer_topics: list[str], ready_timeout_s: float = READY_TIMEOUT_S) -> None:
        self.ready_timeout_s = ready_timeout_s  # how long a restarted host may take (said)
        self._latest = {t: -1 for t in answer_topics}
        self.answers = frozenset(answer_topics)
        self._given_up: set[str] = set()
        # a restarted host's topics are waited for at every tick from its first one on, until
        # they answer one tick together: host name -> (topics, first tick, until which wall time)
        self._rejoin: dict[str, tuple[list[str], int, float]] = {}
        self._rejoin_since: dict[str, int] = {}  # topic -> the first tick it is waited for at
        self._accept: dict[str, Callable[[bytes], bool]] = {}  # ... and which messages count
        self._excused: dict[str, int] = {}  # topic -> a tick it is not waited for at

    @property
    def rejoining(self) -> bool:
        return bool(self._rejoin)

    def rejoin(self, name: str, answer_topics: list[str], since_ns: int, until_wall: float,
               accept: dict[str, Callable[[bytes], bool]] | None = None) -> None:
        """Wait again for a restarted host's ``answer_topics`` (more than answers, too: a
        follower's leader estimate, of which ``accept`` counts only a real estimate) from tick
        ``since_ns`` on, until each has answered (:meth:`rejoined`) or the wall clock passes
        ``until_wall``."""
        if name in self._rejoin:
            return
        for t in answer_topics:
            self._latest.setdefault(t, -1)
            self._given_up.discard(t)
            self._rejoin_since[t] = since_ns
        self._accept.update(accept or {})
        self._rejoin[name] = (answer_topics, since_ns, until_wall)

    def rejoined(self, now_wall: float) -> list[str]:
        """End the rejoins that are complete (each topic has answered a tick since the restart;
        from then on the barrier waits for them at every tick) or out of time; returns what to
        say about each."""
        said = []
        for name, (names, since_ns, until) in list(self._rejoin.items()):
            late = [t for t in names if self._latest[t] < since_ns]
            if late and now_wall <= until:
                continue
            del self._rejoin[name]
            back_ns = min(self._latest[t] for t in names)
            for t in names:
                del self._rejoin_since[t]
                self._accept.pop(t, None)
                if t not in self.answers:
                    del self._latest[t]
            self._given_up.update(t for t in late if t in self.answers)
            said.append(f"{name} answers in full again at t = {back_ns / 1e9:.2f} s" if not late
                        else f"{name} came up, but {', '.join(late)} did not answer within "
                             f"{self.ready_timeout_s:.0f} s: the clock no longer waits for it")
        return said

    def _waited(self, t: str, now_ns: int, rejoining: bool) -> bool:
        if t in self._given_up:
            return False
        since = self._rejoin_since.get(t)
        return since is None or (rejoining and now_ns >= since)

    def heard(self, topic: str, data: bytes) -> bool:
        """Note an answer; True when ``topic`` is one of the controllers' answer topics."""
        stamp = convert.raw_stamp_ns(data) if topic in self._latest else None
        if stamp is None:
            return False
        accept = self._accept.get(topic)
        if accept is not None and not accept(data):
            return True  # a rejoining robot's message that does not count yet
        if stamp > self._latest[topic]:
            self._latest[topic] = stamp
            self._given_up.discard(topic)  # it answers again: wait for it again
        return True

    def answered(self, now_ns: int, rejoining: bool = True) -> bool:
        """Whether every controller waited for has answered ``now_ns`` (without ``rejoining``:
        apart from the restarted ones that do not answer in full yet)."""
        if not self._rejoin_since and not self._excused:  # the hot path: once per answer
            return all(s >= now_ns for t, s in self._latest.items() if t not in self._given_up)
        if self._excused and max(self._excused.values()) < now_ns:
            self._excused = {}  # their tick has passed
        return all(s >= now_ns for t, s in self._latest.items()
                   if self._waited(t, now_ns, rejoining) and self._excused.get(t) != now_ns)

    def excuse(self, answer_topics: list[str], at_ns: int) -> None:
        """Do not wait for these controllers at tick ``at_ns`` (a neighbour of theirs died just
        before it); ticks before it forget the excuses of older ticks."""
        self._excused = {t: s for t, s in self._excused.items() if s >= at_ns}
        self._excused.update((t, at_ns) for t in answer_topics if t in self.answers)

    def drop(self, answer_topics: list[str]) -> None:
        """Stop waiting for these controllers (until they answer); topics that are not answer
        topics are ignored."""
        self._given_up.update(t for t in answer_topics if t in self._latest)

    def waiting(self, now_ns: int) -> list[str]:
        """The controllers waited for that have not answered ``now_ns`` yet."""
        return [t for t, s in self._latest.items() if s < now_ns and self._waited(t, now_ns, True)]

    def silent(self) -> list[str]:
        """The controllers that have never answered."""
        return [t for t, s in self._latest.items() if s < 0 and self._waited(t, 0, False)]

    def give_up(self, now_ns: int, keep_silent: bool = False) -> list[str]:
        """Stop waiting for the controllers late at ``now_ns`` (with ``keep_silent``: except
        those that never answered); returns them."""
        late = [t for t, s in self._latest.items() if s < now_ns and self._waited(t, now_ns, False)
                and not (keep_silent and s < 0)]
        self._given_up.update(late)
        return late


class _TappedExecutor:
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


class _Host:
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


class _Bringups:
    """The bringups of one swarm, each running some of its robots (``--robots``), announce on
    ``/swarm/bringups`` (transient local, so a late bringup hears the earlier ones) as JSON in a
    std_msgs/String (bringup_scripts/bringup/announcements.py).

    - A bringup announces once it hears the whole swarm (its hosts are MATCHED and its recorder
      hears every topic), with ``readers``: how many subscriptions it has of each topic.
    - Each host of another bringup waits until its writers are matched to those readers too
      (host.SERVED): a reader matched to a writer does not mean the writer knows the reader,
      and over a slow link the other half took seconds, while the leader's messages were lost
      for the followers (seen: 3.8 s of missing leader data, 0.20 m of formation error).
    - Once all its hosts are SERVED, a bringup announces again with ``served`` true; the one that
      owns the clock starts it when every other robot is announced served.

    The announcement is repeated every ANNOUNCE_PERIOD_S until the clock runs: over the two-host
    link, a single one sent while the other side's reader had not matched our writer yet was at
    times never delivered (seen in 4 of 16 runs of tests/test_multi_host.py), although both are
    reliable and transient local."""

    def __init__(self, topology: str, name: str, robots: list[str], context: Any) -> None:
        import rclpy
        from std_msgs.msg import String

        self._string = String
        self.topology, self.name, self.own = topology, name, robots
        self.heard: dict[str, announcements.Announcement] = {}  # by bringup name
        self.announced, self.served, self._last = False, False, 0.0
        self._readers: dict[str, int] = {}
        self.node = rclpy.create_node(f"swarm_bringup_{os.getpid()}", context=context)
        self._pub = self.node.create_publisher(String, topics.BRINGUPS, announcements.qos())
        self.node.create_subscription(String, topics.BRINGUPS, self._heard, announcements.qos())

    def _heard(self, msg: Any) -> None:
        said = announcements.decode(msg.data, self.topology)
        if said is not None:
            self.heard[said.name] = said

    def served_robots(self) -> set[str]:
        """The robots of the bringups that announced they are served."""
        return set().union(*(a.robots for a in self.heard.values() if a.served))

    def repeat(self) -> None:
        if time.monotonic() - self._last >= ANNOUNCE_PERIOD_S:
            self.announce(self._readers, self.served)

    def announce(self, readers: dict[str, int], served: bool) -> None:
        self.announced, self.served, self._readers = True, served, readers
        self._last = time.monotonic()
        self._pub.publish(self._string(data=announcements.encode(
            self.topology, self.name, self.own, readers, served)))
