"""What ``swarm run`` is asked for and what it gives back: :class:`RunOptions`, checked against
the topology by :func:`validate`, :class:`RunResult`, and the run's errors."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bringup_scripts.bringup import formation
from formation_core.topology import Topology

READY_TIMEOUT_S = 30.0  # default wall time for the hosts to come up (and for a restarted one)
PEERS_TIMEOUT_S = 30.0  # by default the clock waits this long for the other robots' bringups
TOPOLOGY_COPY = "swarm_topology.yaml"  # the run's topology file, kept beside the bag's files


class RunError(RuntimeError):
    """A run that could not start or finish; the message is one line."""


class RunOptionError(RunError):
    """A run asked for with a bad option (usage: the CLI exits 2, like for a bad topology)."""


class RunInterruptedError(RunError):
    """A run stopped (SIGINT, SIGTERM) before its clock started: no bag worth a report (the CLI
    exits 130, as for a run interrupted later)."""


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
    publish_unread: bool = False  # write to DDS also what no DDS reader reads (reader_gate)
    tap: bool = True  # hosts hand their messages to the recorder through a pipe (swarm_ros/tap.py)
    wait_for_hosts: bool = True  # False: run() returns once the bag is closed; RunResult.finish()
    #   then waits for the host processes to exit (the CLI writes its report meanwhile)
    robots: set[str] | None = None  # host only these robots (a swarm spread over processes)
    external_clock: bool = False  # follow a /clock published elsewhere (replay, another host)
    system_time: bool = False  # no /clock: every node on system time, in real time (real fleets)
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


def validate(topology: Topology, options: RunOptions) -> float:
    """The run's duration [s] once ``options`` are checked against ``topology`` (RunOptionError
    for one that does not fit), with what they imply set (``--kill`` and ``--respawn``: a
    process per robot, the plants apart)."""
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
    if options.system_time:
        refused = ("--lockstep" if options.lockstep else "--speed" if options.speed_given else
                   "--external-clock" if options.external_clock else
                   "--kill" if options.kills else
                   "--respawn" if options.respawn_s is not None else None)
        if refused is not None:
            raise RunOptionError(f"{refused} needs the swarm's simulated clock: --system-time "
                                 "runs on the wall clock, in real time only")
    if options.lockstep and options.external_clock:
        raise RunOptionError("--lockstep needs the supervisor's own clock, not --external-clock")
    return duration_s
