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

import datetime as _dt
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bringup_scripts.bags.writer import BagWriter
from bringup_scripts.bringup import formation, plan, topology_file
from bringup_scripts.bringup.barrier import Barrier, has_estimate
from bringup_scripts.bringup.check import outside_measured_region
from bringup_scripts.bringup.drivers import DriverError, ExternalDrivers
from bringup_scripts.bringup.handshake import Bringups
from bringup_scripts.bringup.intruders import IntruderReport
from bringup_scripts.bringup.options import (
    TOPOLOGY_COPY,
    RunError,
    RunInterruptedError,
    RunOptions,
    RunResult,
    validate,
)
from bringup_scripts.bringup.processes import Host, TappedExecutor, TeardownWatchdog, stacks_on_sigusr1
from bringup_scripts.bringup.progress import OK, WARN, Progress, diagnostic
from formation_core.topology import Topology
from swarm_ros import convert, dds, qos, shm, topics

REJOIN_TICK_S = 1.0  # lockstep: a restarted robot not yet answering in full is waited this long a tick
STALL_TIMEOUT_S = 120.0  # lockstep: no tick for this long (wall) ends the run with an error
DRAIN_QUIET_S = 0.3
# lockstep with host taps: once the last tick is answered, what its hosts published in that turn
# has come with the answers (one write a turn); only DDS topics (/rosout, say) may still trail
TAPPED_DRAIN_QUIET_S = 0.05
DRAIN_MAX_S = 3.0
CHECK_PERIOD_S = 0.02  # wall time between checks of the hosts and drivers while the clock runs
LOCKSTEP_TIMEOUT_S = 2.0  # wall time a robot may take to answer one tick before it is given up
FIRST_ANSWER_TIMEOUT_S = 30.0  # ... and, from the clock's start, to give its first answer
FIRST_ODOMETRY_S = 0.25  # lockstep: a tick waits this long for a silent driver's odometry
DRIVER_SETTLE_S = 1.0  # wall time between the drivers' last match and the first tick
EXTERNAL_IDLE_S = 5.0  # an external /clock silent this long (wall time) ends the run
EXTERNAL_START_S = 60.0  # ... and one that never starts
SLIP_SUFFIX = "/" + topics.SLIP_ESTIMATE


def _say(options: RunOptions, text: str) -> None:
    if not options.quiet:
        print(text, file=sys.stderr, flush=True)


def _warn(text: str) -> None:
    """A degraded run or a warning: said whatever ``--quiet`` says (it silences progress only)."""
    print(text, file=sys.stderr, flush=True)


def run(topology_path: str, options: RunOptions) -> RunResult:
    """Run a topology (or the ``options.robots`` part of it) and record it; see the module doc."""
    topology = topology_file.load(topology_path)
    duration_s = validate(topology, options)
    outside = outside_measured_region(topology)
    if outside is not None:
        _warn(f"swarm: warning: {outside}")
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
        if options.system_time:  # no /clock at all
            self.expected.pop(topics.CLOCK, None)
        self.optional = set(self.expected) - set(plan.recorded_topics(
            topology, self.robots, with_clock=not (options.external_clock or options.system_time)))
        hosted = [r.name for r in topology.robots if self.robots is None or r.name in self.robots]
        # lockstep waits for every controller of the swarm, also those hosted by other bringups
        # (a swarm spread over hosts runs in lockstep on the clock's host); one that does not
        # answer within LOCKSTEP_TIMEOUT_S is no longer waited for until it answers again
        # (and for every safety filter: the filtered command is what reaches the plant)
        self.barrier = Barrier([topics.qualified(r.name, topics.SLIP_ESTIMATE)
                                for r in topology.robots]
                               + [topics.qualified(name, topics.SAFETY)
                                  for name in plan.filtered_robots(topology)],
                               options.ready_timeout_s,
                               provisional={topics.qualified(robot, topics.SLIP_ESTIMATE): odom
                                            for odom, (robot, _) in
                                            plan.external_topics(topology).items()})
        self._tick_wall = 0.0  # lockstep: wall time the current tick went out
        self.progress = Progress(topology, hosted)
        wall_rate = 0.0 if options.lockstep or options.external_clock else \
            topology.rate_hz * options.speed
        self.drivers = ExternalDrivers(topology, self.robots, wall_rate, _warn,
                                       system_time=options.system_time)
        self.start_ns = 0  # on system time: the system time the run started at
        self.intruders = IntruderReport(topology, self.robots, self._degrade)
        self.stop = threading.Event()
        self.now_ns = 0  # simulated time: our clock's, or the last external /clock
        self.clock_seen = False
        self._last_clock_ns = 0  # the latest external /clock
        self._clock_started_wall = 0.0
        self._last_clock_wall = 0.0
        self.clock: Any = None
        self.hooks: list[Callable[[str, bytes], None]] = []  # more readers of every message
        self.closers: list[Callable[[], None]] = []
        self._killed: set[tuple[str, float]] = set()
        self._hosts: list[Host] = []  # the hosts of the run, as _loop restarts them
        self._restarting: list[Host] = []  # lockstep holds the clock until these are READY
        #  (for --ready-timeout at most each: see _settle_restarts)
        self._last_slip: dict[str, bytes] = {}  # latest slip_estimate of each robot (raw)
        self._recorder: Any = None
        # --formation: (due tick, shape, its Switch once the run's node exists), in time order
        self._switches: list[tuple[int, str, Any]] = []
        self._switch_wait = 0.0  # wall time the first due switch began to wait
        self.degraded: list[str] = []  # what _degrade said: the run's give-ups and crashes
        self.bringups: Bringups | None = None  # with --robots: the other bringups of the swarm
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
        stacks_on_sigusr1()
        nodes: list[Any] = []
        writer = BagWriter(self.bag_dir)
        # the bag describes itself: remapped topics (external drivers) are found through this copy
        (self.bag_dir / TOPOLOGY_COPY).write_bytes(self.path.read_bytes())
        wall_start = time.monotonic()
        hosts: list[Host] = []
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
            if not (options.external_clock or options.system_time):
                # One /clock tick per control period: the plants publish odometry on the tick and
                # the controllers answer before the next one, so commands apply with no delay.
                step_ns = convert.period_ns(self.topology.rate_hz)
                pace = (options.speed if (options.speed_given or not options.lockstep)
                        else math.inf)
                self.clock = SimClock(step_ns, pace, lockstep=options.lockstep, qos=qos.DEFAULT,
                                      context=context)
                nodes.append(self.clock)
            recorder = Recorder(writer, self.expected, log_time_ns=(
                                    time.time_ns if options.system_time else lambda: self.now_ns),
                                on_message=self._on_message, context=context)
            nodes.append(recorder)
            self._recorder = recorder
            if self.tapping:
                executor = TappedExecutor(executor, recorder.record_tapped)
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
                self.bringups = Bringups(self.topology.name, self.bag_dir.name,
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
                          + (" (on system time)" if options.system_time else "")
                          + (" (lockstep)" if options.lockstep else ""))
            self._wait_ready(executor, hosts, recorder)
            self._wait_for_other_bringups(executor, hosts, recorder)
            recorder.take_over({t: kind for host in hosts for t, kind in host.tapped.items()})
            recorder.register_expected()
            if self.clock is not None and self.drivers.watches:
                self._settle_drivers(executor)
            if self.clock is not None:
                self.clock.start()
                self._tick_wall = time.monotonic()
            elif options.system_time:
                self.start_ns = time.time_ns()
                _say(options, f"swarm: ready, running on system time from "
                              f"{self.start_ns / convert.NS_PER_S:.3f} s")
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
            watchdog = TeardownWatchdog(self.bag_dir)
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

    def _reap(self, hosts: list[Host]) -> None:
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

    def _start_hosts(self) -> list[Host]:
        options = self.options
        base = [str(self.path), "--executor", options.executor]
        base += [flag for flag, on in (("--no-intra-process", not options.intra_process),
                                       ("--publish-unread", options.publish_unread)) if on]
        if options.external_clock:
            base.append("--external-clock")
        if options.system_time:
            base.append("--system-time")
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
        return [Host(args, self.bag_dir, tap=self._tap_sink) for args in commands]

    def _check_hosts(self, hosts: list[Host]) -> None:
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

    def _restart(self, hosts: list[Host], k: int, at_ns: int) -> None:
        host = hosts[k]
        host.stop()  # closes its log
        # the restarted host's writers wait for the readers the rest of the run has of them
        # (the other hosts' nodes and our recorder): otherwise its first commands could go to
        # a plant whose reader does not know the new writer yet (seen: 2.6 m off its slot)
        prefixes = tuple(f"/{r}/" for r in host.robots)
        readers = {t: n for t, n in self._readers([h for h in hosts if h is not host]).items()
                   if t.startswith(prefixes)}
        hosts[k] = Host([*self._restored(host), "--expect-readers", json.dumps(readers)],
                        self.bag_dir, restart=host.restarts + 1)
        self._restarting.append(hosts[k])
        _say(self.options, f"swarm: restarted {host.name} at t = {at_ns / convert.NS_PER_S:.2f} s")

    def _readers(self, hosts: list[Host]) -> dict[str, int]:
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
        self._tick_wall = time.monotonic()

    def _clock_now_ns(self) -> int | None:
        """The swarm's clock now, which external drivers' stamps must be near: system time, our
        /clock, or the latest external /clock (None before one came: nothing to judge by)."""
        if self.options.system_time:
            return time.time_ns()
        if self.clock is None:
            return self._last_clock_ns if self.clock_seen else None
        return self.now_ns

    def _first_answers_in(self, now_wall: float) -> bool:
        """Lockstep: whether the external robots that have not answered yet let the clock move
        on from this tick (:meth:`Barrier.first_answers_in`)."""
        return self.barrier.first_answers_in(self.now_ns, now_wall - self._tick_wall,
                                             FIRST_ODOMETRY_S, LOCKSTEP_TIMEOUT_S)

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
                                    {t: has_estimate for t in extra})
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

    def _restored(self, host: Host) -> list[str]:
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

    def _apply_kills(self, hosts: list[Host], at_ns: int) -> None:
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

    def _wait_ready(self, executor: Any, hosts: list[Host], recorder: Any) -> None:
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
        raise RunInterruptedError("interrupted before the swarm came up")

    def _announce_when_matched(self, hosts: list[Host], recorder: Any) -> None:
        """Announce our robots on /swarm/bringups once every host hears all its inputs (also
        those of robots hosted elsewhere) and the recorder hears every topic of the swarm; then
        again every ANNOUNCE_PERIOD_S (see :class:`Bringups`)."""
        if self.bringups is None:
            return
        served = all(h.served.is_set() for h in hosts)
        if self.bringups.announced and served == self.bringups.served:
            if self.now_ns == 0:  # until the clock runs (see Bringups)
                self.bringups.repeat()
        elif all(h.matched.is_set() for h in hosts) and not recorder.unmatched():
            first = not self.bringups.announced
            self.bringups.announce(self._readers(hosts), served)
            if first:
                _say(self.options, f"swarm: every topic of the swarm is matched: announced "
                                   f"{', '.join(self.bringups.own)} on {topics.BRINGUPS}")

    def _wait_for_other_bringups(self, executor: Any, hosts: list[Host], recorder: Any) -> None:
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

    def _loop(self, executor: Any, hosts: list[Host], recorder: Any) -> None:
        options = self.options
        started = time.monotonic()
        next_report = started + 1.0
        if self.clock is None and not options.system_time:
            next_report = math.inf
        last_progress_wall = last_tick_wall = next_check = started
        last_tick_ns = self.now_ns
        self._hosts = hosts
        while self.now_ns < self.duration_ns and not self.stop.is_set():
            if options.system_time:
                self.now_ns = min(time.time_ns() - self.start_ns, self.duration_ns)
            before = self.now_ns
            executor.spin_once(timeout_sec=0.01 if options.lockstep else 0.05)
            now = time.monotonic()
            if self.now_ns != before:
                last_progress_wall = now
            elif options.lockstep and self.barrier.answered(self.now_ns) and \
                    self.clock.may_advance() and not self._restarting and \
                    self._first_answers_in(now):
                # the speed cap, the run's start, a restart, or a silent driver's grace ended
                self._advance()
                last_progress_wall = now  # progress too: a paced run is not a silent one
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
                self.intruders.poll(recorder, now)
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

    def _degrade(self, name: str, robot: str, text: str, values: dict[str, str], level: int = WARN
                 ) -> None:
        """Say what degraded (whatever ``--quiet`` says; an OK ``level``: what ended), keep it for
        the run's result, and write it into the bag on /diagnostics at the current time."""
        _warn(text)
        if level > OK:
            self.degraded.append(text)
        if self._recorder is not None:
            stamp = self.now_ns + self.start_ns
            self._recorder.record_own(topics.DIAGNOSTICS, topics.DIAGNOSTICS_TYPE,
                                      diagnostic(name, robot, text, stamp, values, level))

    # -- message hook (the recorder's hot path) --------------------------------------------------

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.options.system_time:
            if self.start_ns and self.now_ns < self.duration_ns:  # the run's time, until its end
                self.now_ns = min(time.time_ns() - self.start_ns, self.duration_ns)
        elif self.clock is None:
            stamp = convert.raw_stamp_ns(data) if topic == topics.CLOCK else None
            if stamp is not None:
                self.now_ns = max(self.now_ns, stamp)
                self._last_clock_ns = stamp  # a replay's --loop goes back in time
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

            stamp = convert.raw_stamp_ns(data)
            if stamp is not None:
                self.barrier.driver_heard(topic, stamp)
            from rclpy.serialization import deserialize_message

            self.drivers.heard(topic, deserialize_message(data, Odometry), self._clock_now_ns())
        for hook in self.hooks:
            hook(topic, data)
        # lockstep: the answer that completes a tick releases the next one at once
        if self.barrier.heard(topic, data) and self.options.lockstep \
                and self.now_ns < self.duration_ns and not self.stop.is_set() \
                and self.barrier.answered(self.now_ns) and self.clock.may_advance() \
                and not self._restarting and self._first_answers_in(time.monotonic()):
            self._advance()
