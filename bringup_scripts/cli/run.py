"""``swarm run TOPOLOGY``: run a swarm, record it to a bag, print its metrics."""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from bringup_scripts.cli.arguments import (
    at_spec,
    kill_spec,
    non_negative_float,
    port,
    positive_float,
)
from swarm_ros import realtime

FOXGLOVE_PORT = 8765  # the Foxglove WebSocket protocol's usual port


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bench import profile
    from bringup_scripts.bringup.options import RunOptions
    from bringup_scripts.bringup.supervisor import run
    from bringup_scripts.report import metrics as report

    profile.install()  # only with SWARM_PROFILE set (swarm bench lockstep --profile)

    if not realtime.enter_or_say(args.realtime):  # before any thread or process: they inherit it
        return 2
    if args.realtime is not None and not args.quiet:
        print(f"swarm: real-time scheduling, SCHED_FIFO {args.realtime}, for every process of the "
              f"run", file=sys.stderr)

    options = RunOptions(
        duration_s=args.duration, out_dir=Path(args.out),
        speed=args.speed if args.speed is not None else 1.0,
        process_per_node=args.process_per_node,
        robots_per_process=args.robots_per_process, separate_sim=args.separate_sim,
        kills=tuple(args.kill or ()), formations=tuple(args.formations or ()),
        respawn_s=args.respawn, quiet=args.quiet, domain_id=args.domain_id,
        run_name=args.name, lockstep=args.lockstep, speed_given=args.speed is not None,
        executor=args.executor, intra_process=not args.no_intra_process,
        publish_unread=args.publish_unread,
        tap=not args.record_over_dds, wait_for_hosts=False, external_clock=args.external_clock,
        system_time=args.system_time,
        robots=set(args.robots.split(",")) if args.robots else None,
        foxglove_port=args.foxglove, peers_timeout_s=args.peers_timeout,
        ready_timeout_s=(RunOptions.ready_timeout_s if args.ready_timeout is None
                         else args.ready_timeout),
    )
    topology_path, cleanup = args.topology, None
    if args.slip_map or args.save_slip_map:
        from bringup_scripts.bringup import slip_maps, topology_file

        try:
            if args.slip_map:
                path, cleanup = slip_maps.with_saved_map(args.topology, args.slip_map)
                topology_path = str(path)
            elif topology_file.load(args.topology).slip_map is None:
                raise slip_maps.SlipMapError(f"--save-slip-map: {args.topology} has no slip_map "
                                             "section: its robots keep no map")
        except (slip_maps.SlipMapError, ValueError) as error:
            print(f"swarm: error: {error}", file=sys.stderr)
            return 2
    try:
        result = run(topology_path, options)
    finally:
        realtime.leave()  # the report and the exit need no real-time priority
        if cleanup is not None:
            cleanup()
    if not args.quiet:
        print(f"swarm: {result.sim_time_s:.1f} s "
              f"{'on system time' if options.system_time else 'simulated'} in "
              f"{result.wall_time_s:.1f} s wall, "
              f"{result.messages} messages"
              + (f" ({result.tapped} through host taps)" if result.tapped else "")
              + f" -> {result.bag_dir}"
              + (" (interrupted)" if result.interrupted else ""), file=sys.stderr)
    if result.degraded:  # whatever --quiet says: a run that degraded says so at its end
        print(f"swarm: the run degraded {len(result.degraded)} time(s), recorded on /diagnostics "
              f"in the bag: {result.degraded[0].removeprefix('swarm: ')}"
              + (" (and more above)" if len(result.degraded) > 1 else ""), file=sys.stderr)
    if args.save_slip_map:
        from bringup_scripts.bringup import slip_maps

        try:
            cells = slip_maps.save_merged(result.bag_dir, args.save_slip_map)
            print(f"swarm: saved the run's merged slip map ({cells} cells) -> "
                  f"{args.save_slip_map}", file=sys.stderr)
        except (slip_maps.SlipMapError, OSError) as error:
            print(f"swarm: error: --save-slip-map: {error}", file=sys.stderr)
    try:  # the host processes finish exiting meanwhile
        metrics = report.compute(result.bag_dir)
        print(report.to_json(metrics) if args.json else report.format_text(metrics), flush=True)
    finally:
        # the bag is closed and the report out: a Ctrl-C now (or a benchmark's SIGINT that
        # crossed the run's own end) would only turn a finished run into a failed exit
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        result.finish()
    return 130 if result.interrupted else 0


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("run", help="run a topology, record it to an MCAP bag, print its metrics")
    p.add_argument("topology", help="a topology file, or the name of a shipped one (leader.yaml)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="simulated seconds (default: the file's)")
    p.add_argument("--out", default="runs", help="directory for the run's bag (default: runs)")
    p.add_argument("--name", default=None, help="bag directory name (default: <topology>_<time>)")
    p.add_argument("--speed", type=positive_float, default=None,
                   help="clock speed, x real time (default 1; with --lockstep: as fast as it goes)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the clock only when every robot has answered the last tick: "
                        "reproducible, never falls behind")
    realtime.add_argument(p, "every process and thread of the run, so that no other process's "
                             "time slice cuts a robot's turn of a tick,")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of every process (default: EventsExecutor)")
    p.add_argument("--no-intra-process", action="store_true",
                   help="keep a robot's links between its own nodes on DDS (default: "
                        "in-process, as rclcpp's intra-process communication)")
    p.add_argument("--publish-unread", action="store_true",
                   help="write every message to DDS, also on topics no DDS reader reads "
                        "(default: a topic goes to DDS only while a reader is matched, read "
                        "at every tick; the bag is the same, swarm_ros/reader_gate.py)")
    p.add_argument("--record-over-dds", action="store_true",
                   help="the recorder subscribes to every topic over DDS (default: each host "
                        "process hands it what it publishes through a pipe, swarm_ros/tap.py; "
                        "always DDS with --kill, --respawn or --robots)")
    p.add_argument("--robots", default=None,
                   help="comma-separated robots to start here (default: all); the others are "
                        "expected from other hosts, drivers or a replay")
    p.add_argument("--external-clock", action="store_true",
                   help="follow a /clock published elsewhere (another bringup, a replay)")
    p.add_argument("--system-time", action="store_true",
                   help="no /clock: every node on system time (use_sim_time false), stamps in "
                        "system time, real time only; for drivers on hardware clocks")
    p.add_argument("--peers-timeout", type=non_negative_float, default=30.0, metavar="S",
                   help="with --robots and our own clock: wait up to S s for the other robots' "
                        "bringups to announce that they are ready (default 30)")
    p.add_argument("--ready-timeout", type=positive_float, default=None, metavar="S",
                   help="wall time the robot processes have to come up (default 30)")
    p.add_argument("--foxglove", action="store_const", const=FOXGLOVE_PORT, default=None,
                   dest="foxglove", help="serve the run over the Foxglove WebSocket protocol on "
                                         f"127.0.0.1:{FOXGLOVE_PORT}")
    p.add_argument("--foxglove-port", type=port, dest="foxglove", metavar="PORT",
                   help="--foxglove on 127.0.0.1:PORT")
    p.add_argument("--process-per-node", action="store_true", help="one OS process per node")
    p.add_argument("--robots-per-process", type=int, default=0, metavar="K",
                   help="host the robots' nodes in processes of K robots each (default: one "
                        "process for all); 1 = a process per robot, which can fail alone")
    p.add_argument("--separate-sim", action="store_true",
                   help="run the plants (sim_robot) in a process of their own, apart from the "
                        "robots' software")
    p.add_argument("--kill", type=kill_spec, action="append", metavar="ROBOT@T",
                   help="fault injection: SIGKILL ROBOT's software process at simulated time T "
                        "(implies --separate-sim and a process per robot); repeatable")
    p.add_argument("--formation", type=at_spec("SHAPE@T", "line@20"), action="append",
                   metavar="SHAPE@T", dest="formations",
                   help="with --lockstep: switch to formation SHAPE (the topology's, 'initial' or "
                        "'line') at simulated time T, as `swarm formation` does; repeatable")
    p.add_argument("--respawn", type=non_negative_float, default=None, metavar="S",
                   help="restart a robot process that died, S simulated seconds later")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: env)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress on stderr (warnings and errors are still said)")
    p.add_argument("--slip-map", metavar="FILE", default=None,
                   help="start every robot from this saved slip map (docs/slip_map.md); the "
                        "topology's slip_map grid, or the file's where it has none")
    p.add_argument("--save-slip-map", metavar="FILE", default=None,
                   help="at the end, save the run's merged slip map to FILE (JSON)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=handle)
