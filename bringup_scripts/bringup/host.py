"""A process hosting some of a swarm's nodes: ``python -m bringup_scripts.bringup.host TOPOLOGY ...``.

Started by ``swarm run`` (one host for all nodes, or one per node). It creates its nodes in one
rclpy context, with one ``/clock`` subscription for all of them (a clock hub), waits (bounded)
until each of their subscriptions hears a publisher, prints ``READY`` on stdout, and spins until
SIGINT/SIGTERM or until its parent process dies.
"""
from __future__ import annotations

import argparse
import faulthandler
import inspect
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from bringup_scripts.bringup import announcements, plan, topology_file
from formation_core.topology import REMAPPABLE, TopologyError
from swarm_ros import dds, topics

if TYPE_CHECKING:
    from swarm_ros.local_links import LocalLinks
    from swarm_ros.profile import Profile

READY = "READY"
TAPPED = "TAPPED"  # followed by the topics our tap hands to the supervisor: {"topic": "type"}
MATCHED = "MATCHED"  # followed by our readers: {"topic": count}
SERVED = "SERVED"


def node_classes() -> dict[str, type]:
    from follower_node.node import FollowerNode
    from leader_controller.node import LeaderController
    from leader_controller.reference_node import ReferenceRobot
    from observer_node.node import ObserverNode
    from safety_filter.node import SafetyFilter
    from sim_robot.node import SimRobot
    from swarm_ros import params

    return {
        params.SIM_ROBOT: SimRobot,
        params.REFERENCE_ROBOT: ReferenceRobot,
        params.LEADER_CONTROLLER: LeaderController,
        params.OBSERVER: ObserverNode,
        params.FOLLOWER: FollowerNode,
        params.SAFETY_FILTER: SafetyFilter,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bringup_scripts.bringup.host")
    parser.add_argument("topology")
    parser.add_argument("--robots", default="", help="comma-separated robot names (default all)")
    parser.add_argument("--node-index", type=int, default=-1, help="host only this planned node")
    parser.add_argument("--param", action="append", default=[], metavar="ROBOT:NAME=VALUE",
                        help="override a parameter of ROBOT's nodes that declare it (a float)")
    parser.add_argument("--kinds", choices=("all", "sims", "controllers"), default="all",
                        help="host only the plants (the simulated world) or only the robots' "
                             "software (everything but sim_robot)")
    parser.add_argument("--match-timeout", type=float, default=15.0)
    parser.add_argument("--external-clock", action="store_true",
                        help="do not wait for a /clock publisher before READY")
    parser.add_argument("--system-time", action="store_true",
                        help="no /clock: the nodes on system time, ticks from a wall timer")
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="rclpy.experimental.EventsExecutor (default) or SingleThreadedExecutor")
    parser.add_argument("--no-intra-process", action="store_true",
                        help="keep every link between our own nodes on DDS (default: a robot's "
                             "links between its own nodes in-process, swarm_ros/local_links.py)")
    parser.add_argument("--publish-unread", action="store_true",
                        help="write every message to DDS, also on topics no DDS reader reads "
                             "(default: only while one does, swarm_ros/reader_gate.py)")
    parser.add_argument("--tap-fd", type=int, default=-1, metavar="FD",
                        help="also hand every message we publish to the supervisor's recorder "
                             "through this pipe (swarm_ros/tap.py)")
    parser.add_argument("--bringup-robots", default="",
                        help="the robots of our bringup, when other bringups run the rest of the "
                             "swarm: print SERVED once their announced readers hear our writers")
    parser.add_argument("--expect-readers", default="", metavar="JSON",
                        help='{"topic": n}: before READY, wait (bounded by --match-timeout) '
                             "until our writers of each topic are matched to n readers beside "
                             "our own (a restart: the others' readers must know our new writers)")
    args = parser.parse_args(argv)
    try:
        expect = {str(t): int(n) for t, n in json.loads(args.expect_readers or "{}").items()}
    except (ValueError, TypeError, AttributeError):
        print(f"error: --expect-readers {args.expect_readers!r}: expected a JSON object of "
              "counts", file=sys.stderr)
        return 2
    try:
        topology = topology_file.load(args.topology)
    except TopologyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    robots = set(args.robots.split(",")) if args.robots else None
    launches = plan.plan_nodes(topology, robots)
    if args.node_index >= 0:
        launches = [launches[args.node_index]]
    try:
        for spec in args.param:
            launches = plan.with_parameter(launches, spec)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.kinds != "all":
        launches = [n for n in launches if (n.kind == "sim_robot") == (args.kinds == "sims")]

    try:
        dds.configure()
    except dds.DdsConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    stop = {"flag": False}

    def request_stop(signum: int, frame: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, request_stop)
    if hasattr(signal, "SIGUSR1"):  # the supervisor asks a hung host where it is (into its log)
        faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    signal.signal(signal.SIGTERM, request_stop)
    parent = os.getppid()

    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    if args.executor == "events":
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=context)
    else:
        executor = SingleThreadedExecutor(context=context)
    nodes: list = []
    tap = None
    from swarm_ros import profile as profiling

    profile = profiling.start("host")
    spin_once = executor.spin_once
    try:
        links = build_nodes(nodes, launches, context, executor, not args.no_intra_process,
                            rate_hz=topology.rate_hz if args.system_time else None,
                            gate=not args.publish_unread, profile=profile)
        if args.tap_fd >= 0:
            from swarm_ros.tap import Tap

            tap = Tap(args.tap_fd)
            print(TAPPED, json.dumps(tap.connect(nodes)), flush=True)
        if profile is not None:  # what the links and the tap add to a publish, and the loop's parts
            profiling.publishers(profile, nodes, "links + tap")
            spin_once = profile.wrap(spin_once, ("loop", "executor", "spin_once"), cpu=True)
            profile.patch(links, "deliver", ("loop", "links", "deliver"))
            if tap is not None:
                profile.patch(tap, "flush", ("loop", "tap", "flush (pipe write)"), cpu=True)

        def spin(timeout_sec: float) -> None:
            """One turn of the executor, then what our nodes sent each other meanwhile, then
            what they published to the supervisor's recorder (if tapped)."""
            spin_once(timeout_sec=timeout_sec)
            links.deliver()
            if tap is not None:
                tap.flush()

        # inputs from robots hosted elsewhere (another host, a driver, a replay) and the clock of
        # an external source may come later: only our own robots' topics are waited for
        # (the supervisor waits for external drivers, with their own time-out and error)
        foreign = {f"/{r.name}/" for r in topology.robots if robots is not None
                   and r.name not in robots}
        drivers = set(plan.external_topics(topology, robots))
        external = set(plan.external_topics(topology)) | {
            r.topic(name) for r in topology.robots if robots is not None and r.name not in robots
            for name in REMAPPABLE}
        deadline = time.monotonic() + args.match_timeout
        while not stop["flag"]:
            unmatched = [
                f"{node.get_namespace()}/{node.get_name()}: {sub.topic_name}"
                for node in nodes for sub in node.subscriptions
                if sub.get_publisher_count() == 0
                and not (args.external_clock and sub.topic_name == "/clock")
                and not any(sub.topic_name.startswith(prefix) for prefix in foreign)
                and sub.topic_name not in external
            ]
            # our own robots' drivers are waited for too, without a time-out of ours (the
            # supervisor gives them driver_timeout_s and says what is missing): a driver's first
            # odometry published before our controllers match it would be lost, and in lockstep
            # the clock would wait for an answer to it
            waiting = [sub.topic_name for node in nodes for sub in node.subscriptions
                       if sub.topic_name in drivers and sub.get_publisher_count() == 0]
            if not unmatched and not waiting:
                break
            if not unmatched:
                spin(0.02)
                continue
            if time.monotonic() > deadline:
                print(f"error: no publisher for {unmatched[0]} after {args.match_timeout:.0f} s"
                      f" ({len(unmatched)} unmatched)", file=sys.stderr)
                return 3
            spin(0.02)
        if expect:
            _await_readers(spin, nodes, expect, deadline, stop)
        print(READY, flush=True)
        # then MATCHED once every subscription hears a publisher, also those to robots hosted
        # elsewhere and to an external clock, and SERVED once the readers the other bringups
        # announced are matched to our writers: the bringup that owns the clock starts it only
        # then (a message sent before would be lost for a reader not yet matched)
        peers = (_Peers(nodes[0], topology.name, set(args.bringup_robots.split(",")),
                        {r.name for r in topology.robots}) if args.bringup_robots else None)
        local = _readers(nodes)  # the nodes and their subscriptions are all made by now
        matched = served = False
        while not stop["flag"] and os.getppid() == parent:
            done = matched and (served or peers is None)
            spin(0.1 if done else 0.05)
            if not matched and all(sub.get_publisher_count() > 0
                                   for node in nodes for sub in node.subscriptions):
                matched = True
                print(MATCHED, json.dumps(local), flush=True)
            if matched and not served and peers is not None and peers.serve(nodes, local):
                served = True
                print(SERVED, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if tap is not None:
            tap.close()
        if profile is not None:
            profile.dump(os.environ[profiling.ENV])
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0


def build_nodes(nodes: list, launches: list, context: Any, executor: Any,
                intra_process: bool = True, rate_hz: float | None = None, gate: bool = True,
                profile: Profile | None = None) -> LocalLinks:
    """Create the planned nodes in ``context``, append them to ``nodes`` as they are made (the
    caller destroys them, also after an error) and add them to ``executor``: a clock hub first
    (one ``/clock`` subscription for all, swarm_ros/ticks.py), then ``launches`` in their order.
    Returns the in-process links between each robot's own nodes (left empty when not
    ``intra_process``: every link on DDS), which the hub delivers after each tick handler, so
    each robot's controller answers within its robot's turn of a tick. With ``rate_hz`` the
    swarm is on system time: no /clock, the hub ticks from a wall timer at that rate, and every
    node stays on system time (use_sim_time false). With ``gate``, a message goes to DDS only
    while its writer has a DDS reader (swarm_ros/reader_gate.py), read by the hub at each tick;
    the links get every message either way. With ``profile``, the nodes' callbacks, the codec
    and the DDS writes are timed (swarm_ros/profile.py)."""
    import rclpy
    from rclpy.parameter import Parameter

    from swarm_ros import convert, params, qos
    from swarm_ros.local_links import LocalLinks
    from swarm_ros.ticks import ClockHub

    classes = node_classes()
    # one /clock subscription for the whole process (swarm_ros/ticks.py): the nodes' own
    # time sources stay off (created with use_sim_time False) and the hub sets their clocks
    # instead; each then says use_sim_time true, as it is (report_sim_time)
    hub_node = rclpy.create_node(f"clock_hub_{os.getpid()}", context=context)
    nodes.append(hub_node)
    executor.add_node(hub_node)
    hub = ClockHub(hub_node, None if rate_hz is None else convert.period_ns(rate_hz))
    for launch in launches:
        overrides = [Parameter(k, value=False if k == "use_sim_time" else v)
                     for k, v in launch.parameters]
        if rate_hz is not None and launch.kind == params.REFERENCE_ROBOT:
            overrides.append(Parameter("from_first_tick", value=True))  # system time
        cls = classes[launch.kind]
        ticked = {"clock_hub": hub} if "clock_hub" in inspect.signature(cls).parameters else {}
        node = cls(namespace=launch.robot, context=context, parameter_overrides=overrides,
                   cli_args=launch.ros_arguments() or None, qos=qos.DEFAULT, **ticked)
        hub.attach(node)
        if dict(launch.parameters).get("use_sim_time") and not hub.system_time:
            report_sim_time(node)
        nodes.append(node)
        executor.add_node(node)
    if profile is not None:
        from swarm_ros import profile as profiling

        profiling.codec(profile)
        profiling.publishers(profile, nodes, "publish")
    before: list[Callable[[], object]] = [] if profile is None else [profile.tick]
    if gate:
        from swarm_ros.reader_gate import ReaderGate

        readers = ReaderGate()
        readers.connect(nodes)
        before.append(readers.refresh if profile is None else
                      profile.wrap(readers.refresh, ("loop", "reader gate", "refresh")))
    if len(before) == 1:
        hub.before(before[0])
    elif before:
        hub.before(lambda: [prepare() for prepare in before])
    links = LocalLinks()
    if intra_process:
        links.connect(nodes)
        # each robot's turn of a tick ends with its controller's answer (swarm_ros/ticks.py)
        hub.between(links.deliver)
    if profile is not None:
        profiling.callbacks(profile, nodes, hub, links)
    return links


def report_sim_time(node: Any) -> None:
    """Make ``node`` (created with use_sim_time False and attached to a clock hub) say
    ``use_sim_time: true``, which it does follow (through the hub), without its own time source
    subscribing to /clock a second time: rclpy's TimeSource subscribes when the parameter turns
    true through its set-parameters callback (rclpy/time_source.py), so that callback goes first.
    The node's own callbacks see the change as usual; a later change of use_sim_time is refused
    (the hub would keep driving its clock)."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter

    source = getattr(node, "_time_source", None)  # rclpy.node.Node's own, since Humble
    if source is None:
        raise RuntimeError(f"{node.get_fully_qualified_name()}: rclpy's Node has no _time_source: "
                           "cannot report use_sim_time without a second /clock subscription")
    node.remove_on_set_parameters_callback(source._on_parameter_event)
    result = node.set_parameters([Parameter("use_sim_time", value=True)])[0]
    if not result.successful:
        raise RuntimeError(f"{node.get_fully_qualified_name()}: use_sim_time refused: "
                           f"{result.reason}")

    def keep(changes: list) -> SetParametersResult:
        if any(c.name == "use_sim_time" and c.value is not True for c in changes):
            return SetParametersResult(successful=False, reason=(
                "use_sim_time stays true: this node follows /clock through its process's clock "
                "hub (swarm_ros/ticks.py)"))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(keep)


def _await_readers(spin: Callable[[float], None], nodes: list, expect: dict[str, int], deadline: float,
                   stop: dict[str, bool]) -> None:
    """Spin until each of our writers of a topic in ``expect`` is matched to that many readers
    besides ours (writer side: a reader that matched us does not mean we know it); at the
    deadline say which are short, once, and go on."""
    local = _readers(nodes)
    need = {t: n + local.get(t, 0) for t, n in expect.items()}
    writers = [pub for node in nodes for pub in node.publishers if pub.topic_name in need]
    short: list[str] = []
    while not stop["flag"]:
        counts = [(pub.topic_name, pub.get_subscription_count()) for pub in writers]
        short = [f"{t} ({n} of {need[t]} readers)" for t, n in counts if n < need[t]]
        if not short or time.monotonic() > deadline:
            break
        spin(0.02)
    if short:
        print(f"warning: READY with writers not yet matched to every reader: {', '.join(short)}",
              file=sys.stderr, flush=True)


def _readers(nodes: list) -> dict[str, int]:
    """How many subscriptions our nodes have, by topic."""
    counts: dict[str, int] = {}
    for node in nodes:
        for sub in node.subscriptions:
            counts[sub.topic_name] = counts.get(sub.topic_name, 0) + 1
    return counts


class _Peers:
    """The announcements of the other bringups of our swarm (bringup_scripts/bringup/handshake.py, topic
    ``/swarm/bringups``), as heard by this host: their robots and how many readers they have of
    each topic (their hosts' nodes and their recorder)."""

    def __init__(self, node, topology: str, ours: set[str], everyone: set[str]) -> None:
        from std_msgs.msg import String

        self.topology, self.ours, self.others = topology, ours, everyone - ours
        self.readers: dict[str, dict[str, int]] = {}  # bringup name -> topic -> readers
        self.robots: dict[str, frozenset[str]] = {}
        node.create_subscription(String, topics.BRINGUPS, self._heard, announcements.qos())

    def _heard(self, msg) -> None:
        said = announcements.decode(msg.data, self.topology)
        if said is not None and not said.robots <= self.ours:  # ours is not a peer
            self.robots[said.name], self.readers[said.name] = said.robots, said.readers

    def serve(self, nodes: list, local: dict[str, int]) -> bool:
        """Whether every other robot's bringup has been heard and each of our writers is matched
        to at least our own readers of its topic (``local``, see :func:`_readers`) and all those
        the others announced."""
        if not self.others <= set().union(*self.robots.values()):
            return False
        return all(pub.get_subscription_count() >= local.get(pub.topic_name, 0) + sum(
                   readers.get(pub.topic_name, 0) for readers in self.readers.values())
                   for node in nodes for pub in node.publishers)


if __name__ == "__main__":
    sys.exit(main())
