"""A swarm from a ROS 2 launch file: ``ros2 launch bringup_scripts swarm.launch.py topology:=FILE``.

The launch file (``ros_ws/src/bringup_scripts/launch/swarm.launch.py``, installed into
``share/bringup_scripts/launch``) is generic and thin: at launch time an ``OpaqueFunction`` reads
its arguments and asks this module what to start, which this module takes from the plan of
``swarm run`` (:func:`bringup_scripts.bringup.plan.plan_nodes`). Nothing of what runs is
written twice. docs/launch.md.

- :func:`launch_entities`: what to start, as plain data (no ``launch`` import): every planned
  node (its package and executable, namespace, name, parameters and remappings), and the
  process of the simulation clock and the recorder; tests compare it with the plan;
- :func:`launch_actions`: the same as ``launch_ros.actions.Node`` and
  ``launch.actions.ExecuteProcess`` actions. ``launch`` and ``launch_ros`` are imported there
  only: a Jazzy install has them, the PyPI wheels do not;
- ``python -m bringup_scripts.bringup.launch TOPOLOGY``: that process (:func:`run`): the clock
  of ``swarm run`` (:class:`sim_robot.clock.SimClock`, node ``sim_clock``) paced by the wall
  clock, and its recorder (node ``swarm_recorder``, with the topics the plan expects, and so
  its ``/diagnostics``), in one process as the supervisor of ``swarm run`` holds them, so that
  the first tick waits until the recorder hears every node; the run's duration ends it, and so
  the launch.

Lockstep is ``swarm run``'s alone (its barrier lives in the supervisor): a launched swarm runs in
real time, as ``swarm run`` without ``--lockstep`` does.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.bringup.options import TOPOLOGY_COPY
from swarm_ros import params, topics

MODULE = "bringup_scripts.bringup.launch"
# (name, default or None when required, description): the launch file's arguments
ARGUMENTS: tuple[tuple[str, str | None, str], ...] = (
    ("topology", None, "topology file, or the name of a shipped one (triangle.yaml)"),
    ("robots", "", "comma-separated robots to start (default: all), as swarm run --robots"),
    ("duration", "", "simulated seconds until the launch ends (default: the topology's "
                     "duration_s; 0: until Ctrl-C)"),
    ("speed", "1.0", "simulated time per wall-clock second"),
    ("clock", "true", "start the simulation clock (false: /clock comes from elsewhere)"),
    ("record", "true", "record every topic into a bag under out, with /diagnostics"),
    ("out", "runs", "directory of the bag"),
)
# node kind -> (ROS package, executable): `ros2 run PACKAGE EXECUTABLE`, the entry points of
# ros_ws/src/<package>/setup.py
EXECUTABLES = {
    params.SIM_ROBOT: ("sim_robot", "sim_robot"),
    params.REFERENCE_ROBOT: ("leader_controller", "reference_robot"),
    params.LEADER_CONTROLLER: ("leader_controller", "leader_controller"),
    params.OBSERVER: ("observer_node", "observer_node"),
    params.FOLLOWER: ("follower_node", "follower_node"),
    params.SAFETY_FILTER: ("safety_filter", "safety_filter"),
}
BRINGUP_NAME = "swarm_bringup"  # the process of the clock (node sim_clock) and the recorder
WAIT_S = 60.0  # the clock waits this long at most for the swarm to come up
SETTLE_S = 0.5  # ... and this long after, for the nodes' side of each match


@dataclass(frozen=True)
class LaunchEntity:
    """One thing a launch starts: a node (``package`` and ``executable``, as ``ros2 run``
    finds them) or a process (``command``); ``ends_launch``: its exit ends the launch."""

    name: str
    namespace: str = ""
    package: str = ""
    executable: str = ""
    parameters: tuple[tuple[str, Any], ...] = ()
    remappings: tuple[tuple[str, str], ...] = ()
    command: tuple[str, ...] = ()
    ends_launch: bool = False


def launch_entities(topology: str, robots: str = "", duration: str = "", speed: str = "1.0",
                    clock: str = "true", record: str = "true", out: str = "runs",
                    python: str = sys.executable) -> list[LaunchEntity]:
    """What ``swarm.launch.py`` starts for these arguments (as strings, as a launch gives them):
    the process of the clock and the recorder (when either is wanted; as ``swarm run`` starts
    them before its hosts), then every node of ``plan_nodes(topology, robots)``, in the plan's
    order."""
    model = topology_file.load(topology)
    path = str(topology_file.resolve(topology).resolve())
    chosen = {r for r in robots.split(",") if r} or None
    out_entities = []
    recording, ticking = _true(record, "record"), _true(clock, "clock")
    if recording or ticking:
        float(speed)  # a bad value fails here, in one line, not in the process
        out_entities.append(LaunchEntity(BRINGUP_NAME, command=(
            python, "-m", MODULE, path, "--speed", speed,
            *(("--robots", robots) if chosen else ()),
            *(("--duration", duration) if duration else ()),
            *(("--out", str(Path(out).resolve())) if recording else ()),
            *(() if ticking else ("--no-clock",))), ends_launch=ticking))
    for node in plan.plan_nodes(model, chosen):
        package, executable = EXECUTABLES[node.kind]
        out_entities.append(LaunchEntity(node.kind, node.robot, package, executable,
                                         node.parameters, node.remaps))
    return out_entities


def _true(text: str, name: str) -> bool:
    value = {"true": True, "false": False}.get(str(text).strip().lower())
    if value is None:
        raise ValueError(f"launch argument {name}:={text}: expected true or false")
    return value


def launch_actions(configuration: Mapping[str, str]) -> list[Any]:
    """:func:`launch_entities` of a launch's configuration (its arguments) as launch actions."""
    from launch.actions import ExecuteProcess, Shutdown
    from launch_ros.actions import Node

    given = {name: configuration[name] for name, _, _ in ARGUMENTS if name in configuration}
    actions: list[Any] = []
    for e in launch_entities(**given):
        if e.executable:
            actions.append(Node(package=e.package, executable=e.executable, namespace=e.namespace,
                                name=e.name, parameters=[dict(e.parameters)],
                                remappings=list(e.remappings), output="screen"))
        else:
            actions.append(ExecuteProcess(
                cmd=list(e.command), name=e.name, output="screen",
                on_exit=[Shutdown(reason=f"{e.name} ended the run")] if e.ends_launch else None))
    return actions


def launch_description() -> Any:
    """The whole LaunchDescription: the arguments, and an OpaqueFunction that reads them at
    launch time (what ``swarm.launch.py`` returns)."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    declared = [DeclareLaunchArgument(name, description=text) if default is None else
                DeclareLaunchArgument(name, default_value=default, description=text)
                for name, default, text in ARGUMENTS]
    return LaunchDescription([*declared, OpaqueFunction(
        function=lambda context, *_, **__: launch_actions(context.launch_configurations))])


# -- the launch's own process: clock and recorder ------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m bringup_scripts.bringup.launch TOPOLOGY``: see :func:`run`."""
    parser = argparse.ArgumentParser(prog=f"python -m {MODULE}",
                                     description="the clock and recorder of a launched swarm")
    parser.add_argument("topology")
    parser.add_argument("--robots", default="", help="the robots launched (default: all)")
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds, then exit (default: the topology's; 0: never)")
    parser.add_argument("--no-clock", dest="clock", action="store_false",
                        help="no clock: /clock comes from elsewhere (run until SIGINT)")
    parser.add_argument("--out", default=None, help="record a bag into this directory")
    parser.add_argument("--wait", type=float, default=WAIT_S,
                        help="longest wait (wall seconds) for the swarm before the first tick")
    return run(parser.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """The clock and the recorder of ``swarm run``, in one process as there (the recorder's
    readers are its own to check): once every planned node hears the clock and the recorder
    hears every planned topic (:func:`_missing`, bounded by ``--wait``), tick in real time until
    the duration or SIGINT/SIGTERM, then let the recorder take what is still on its way."""
    from bringup_scripts.bags.recorder import Recorder, drain
    from bringup_scripts.bags.writer import BagWriter
    from swarm_ros import convert, dds, qos

    topology = topology_file.load(args.topology)
    duration_s = topology.duration_s if args.duration is None else args.duration
    robots = {r for r in args.robots.split(",") if r} or None
    wanted = {(n.kind, f"/{n.robot}") for n in plan.plan_nodes(topology, robots)}
    dds.configure()
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from sim_robot.clock import SimClock

    stop = {"now": False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.update(now=True))
    heard = {"ns": 0}  # without our clock: the last /clock heard, for the log times

    def on_message(topic: str, data: bytes) -> None:
        if topic == topics.CLOCK:
            heard["ns"] = max(heard["ns"], convert.raw_stamp_ns(data) or 0)

    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=context)
    clock = SimClock(convert.period_ns(topology.rate_hz), args.speed, qos=qos.DEFAULT,
                     context=context) if args.clock else None
    writer = recorder = None
    try:
        if args.out is not None:
            stamp = _dt.datetime.now().strftime("%Y%m%d_%H%M%S")
            writer = BagWriter(Path(args.out) / f"{topology.name}_{stamp}")
            (writer.bag_dir / TOPOLOGY_COPY).write_bytes(
                topology_file.resolve(args.topology).read_bytes())
            recorder = Recorder(writer, plan.recorded_topics(topology),
                                log_time_ns=(lambda: clock.now_ns) if clock else lambda: heard["ns"],
                                on_message=None if clock else on_message, context=context)
            executor.add_node(recorder)
            print(f"swarm: recording to {writer.bag_dir}", file=sys.stderr, flush=True)
        if clock is not None:
            executor.add_node(clock)
            ours = set(plan.recorded_topics(topology, robots, with_clock=False))
            _await_swarm(executor, clock, recorder, wanted, ours, args.wait, stop)
            if recorder is not None:  # as swarm run's supervisor does: /rosout and every
                recorder.register_expected()  # matched topic in the bag before the first tick
            clock.start()
        end_ns = int(round(duration_s * convert.NS_PER_S))
        while not stop["now"] and (clock is None or end_ns <= 0 or clock.now_ns < end_ns):
            executor.spin_once(timeout_sec=0.05)
        if clock is not None:
            clock.stop()
        if recorder is not None:
            drain(executor, recorder)
            print(f"swarm: recorded {recorder.received} messages: swarm report {writer.bag_dir}",
                  file=sys.stderr, flush=True)
    finally:
        executor.shutdown()
        for node in (clock, recorder):
            if node is not None:
                node.destroy_node()
        if writer is not None:
            writer.close()
        rclpy.try_shutdown(context=context)
    return 0


def _await_swarm(executor: Any, clock: Any, recorder: Any, wanted: set[tuple[str, str]],
                 recorded: set[str], wait_s: float, stop: dict[str, bool]) -> None:
    """Spin until nothing is :func:`_missing` for SETTLE_S (discovery reports endpoints one by
    one), or ``wait_s`` has passed (then say what is missing)."""
    deadline = time.monotonic() + wait_s
    ready_since = None
    while not stop["now"]:
        missing = _missing(clock, recorder, wanted, recorded)
        now = time.monotonic()
        ready_since = None if missing else (ready_since or now)
        if ready_since is not None and now - ready_since >= SETTLE_S:
            return
        if now > deadline:
            print(f"swarm: warning: starting the clock after {wait_s:g} s without "
                  + "; ".join(missing), file=sys.stderr, flush=True)
            return
        executor.spin_once(timeout_sec=0.05)


def _missing(clock: Any, recorder: Any, wanted: set[tuple[str, str]],
             recorded: set[str]) -> list[str]:
    """What the launched swarm lacks before its first tick: a planned node not on the graph or
    without a /clock reader, a /clock reader not matched to the clock (a plant would miss the
    first ticks), a planned topic whose publisher the recorder has not matched."""
    missing = sorted(f"{ns}/{kind}" for kind, ns in wanted
                     - set(clock.get_node_names_and_namespaces()))
    readers = clock.get_subscriptions_info_by_topic(topics.CLOCK)
    hearing = {(i.node_name, i.node_namespace) for i in readers}
    missing += sorted(f"/clock in {ns}/{kind}" for kind, ns in wanted - hearing)
    if clock.clock_subscribers() < len(readers):
        missing.append(f"{len(readers) - clock.clock_subscribers()} /clock reader(s) unmatched")
    if recorder is not None:
        missing += [f"a publisher of {t}" for t in recorder.unmatched() if t in recorded]
    return missing


if __name__ == "__main__":
    sys.exit(main())
