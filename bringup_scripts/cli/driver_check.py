"""``swarm driver-check ROBOT...``: check live drivers against the driver contract (docs/drivers.md).

One line per check with pass / FAIL / skip; exit 0 when nothing failed, 1 otherwise, 2 for bad
input. The checks themselves are ``bringup_scripts/bringup/driver_check.py`` (bringup's contract
checks, ``bringup/drivers.py``, on the graph and on each message).
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from bringup_scripts.cli.arguments import json_text, positive_float

USAGE = 2


def targets(args: argparse.Namespace) -> list[Any]:
    """The drivers to check: the robots named (their topics from the topology when one is given,
    else the defaults), or every ``driver: external`` robot of the topology."""
    from bringup_scripts.bringup import topology_file
    from bringup_scripts.bringup.driver_check import DriverCheckError, DriverTarget
    from bringup_scripts.bringup.topology_parser import NAME_PATTERN, TOPIC_PATTERN
    from formation_core.topology import Driver
    from swarm_ros import params, topics

    def topic(name: str, robot: str, what: str) -> str:
        if not TOPIC_PATTERN.match(name):
            raise DriverCheckError(f"{what} {name!r}: must be a ROS topic name like driver/odom "
                                   "or /mocap/r1/odom")
        return name if name.startswith("/") else f"/{robot}/{name}"

    robots = list(args.robots)
    if len(robots) != 1 and (args.odom or args.cmd_vel):
        raise DriverCheckError("--odom and --cmd-vel name one robot's topics: give one ROBOT")
    out = []
    if args.topology is not None:
        topology = topology_file.load(args.topology)
        names = [r.name for r in topology.robots]
        if not robots:
            robots = [r.name for r in topology.robots if r.driver is Driver.EXTERNAL]
            if not robots:
                raise DriverCheckError(f"{args.topology}: no robot has driver: external; name the "
                                       f"robots to check ({', '.join(names)})")
        for name in robots:
            if name not in names:
                raise DriverCheckError(f"robot {name!r} is not in {args.topology} "
                                       f"(robots: {', '.join(names)})")
            spec = topology.robot(name)
            stamped = spec.cmd_vel_stamped if args.cmd_vel_type is None else (
                args.cmd_vel_type == "twist_stamped")
            out.append(DriverTarget(
                name, topic(args.odom, name, "--odom") if args.odom else spec.topic(topics.ODOM),
                topic(args.cmd_vel, name, "--cmd-vel") if args.cmd_vel else spec.topic(topics.CMD_VEL),
                topics.cmd_vel_type(stamped), args.rate or topology.rate_hz))
        return out
    if not robots:
        raise DriverCheckError("name the robot(s) to check, or give --topology FILE")
    rate = args.rate or float(params.node_defaults(params.SIM_ROBOT)["rate_hz"])
    for name in robots:
        if not NAME_PATTERN.match(name):
            raise DriverCheckError(f"robot {name!r}: must be a name like f2 (letters, digits, _)")
        out.append(DriverTarget(name, topic(args.odom or topics.ODOM, name, "--odom"),
                                topic(args.cmd_vel or topics.CMD_VEL, name, "--cmd-vel"),
                                topics.cmd_vel_type(args.cmd_vel_type == "twist_stamped"), rate))
    return out


def handle(args: argparse.Namespace) -> int:
    from bringup_scripts.bringup import driver_check

    try:
        chosen = targets(args)
    except driver_check.DriverCheckError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return USAGE
    say = (lambda line: None) if args.quiet or args.json else (
        lambda line: print(line, file=sys.stderr, flush=True))
    checked = driver_check.check_drivers(chosen, clock=args.clock, move=args.move,
                                         motion=not args.no_motion, slip_free=args.slip_free,
                                         say=say)
    data = driver_check.as_data(checked, chosen)
    print(json_text(data) if args.json else driver_check.format_text(checked, chosen))
    return 0 if data["ok"] else 1


def add_parser(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "driver-check", help="check running robot drivers against the driver contract "
                             "(docs/drivers.md), in at most 15 s",
        description="Check live drivers against the driver contract (docs/drivers.md): topics, "
                    "types, QoS, odometry rate and jitter, the clock of its stamps, frame ids, TF, "
                    "the command watchdog (a small turn in place), and with --move whether the "
                    "pose sees real motion. Run it with the driver alone in its ROS_DOMAIN_ID: it "
                    "publishes /clock itself. Exit 0: every check passed or was skipped; 1: one "
                    "failed; 2: bad input.")
    p.add_argument("robots", nargs="*", metavar="ROBOT",
                   help="robot(s) to check (default with --topology: every driver: external robot)")
    p.add_argument("--topology", metavar="FILE",
                   help="take topics, cmd_vel_type and rate_hz from this topology file")
    p.add_argument("--odom", metavar="TOPIC", help="odometry topic (default /<robot>/odom)")
    p.add_argument("--cmd-vel", metavar="TOPIC", help="command topic (default /<robot>/cmd_vel)")
    p.add_argument("--cmd-vel-type", choices=("twist", "twist_stamped"),
                   help="the command type the swarm sends (default: the topology's, else twist)")
    p.add_argument("--rate", type=positive_float, metavar="HZ",
                   help="the swarm's rate_hz (default: the topology's, else 50)")
    p.add_argument("--clock", choices=("sim", "system"), default="sim",
                   help="sim (default): publish /clock and expect stamps on it (use_sim_time); "
                        "system: no /clock, expect system-time stamps")
    p.add_argument("--move", action="store_true",
                   help="also drive 15 cm straight ahead: tells a real pose from encoder odometry")
    p.add_argument("--no-motion", action="store_true",
                   help="send no command at all (the watchdog check is skipped)")
    p.add_argument("--slip-free", action="store_true",
                   help="the robot does not slip here: a pose moving exactly as commanded passes")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=handle)
