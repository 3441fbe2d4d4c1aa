"""What runs for a topology: every node with its namespace and parameters, and every topic.

Pure data (no rclpy): the host process instantiates it, the recorder subscribes from it, tests
read it. The single mapping from topology fields to node parameters.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from formation_core.topology import Driver, Role, Topology, hop_depths
from swarm_ros import links, params, topics


@dataclass(frozen=True)
class NodeLaunch:
    kind: str  # sim_robot, reference_robot, leader_controller, ...
    robot: str  # namespace
    parameters: tuple[tuple[str, Any], ...]
    remaps: tuple[tuple[str, str], ...] = ()  # ROS remapping rules (absolute from, absolute to)

    @property
    def label(self) -> str:
        return f"/{self.robot}/{self.kind}"

    def ros_arguments(self) -> list[str]:
        """The node's ``cli_args``: its remapping rules, as ``ros2 run ... --ros-args -r`` takes them."""
        if not self.remaps:
            return []
        args = ["--ros-args"]
        for source, target in self.remaps:
            args += ["-r", f"{source}:={target}"]
        return args


def remap_rules(topology: Topology) -> tuple[tuple[str, str], ...]:
    """Every remapped topic of the swarm as (default name, actual name): applied to every node, so
    that, e.g., an observer hearing the leader finds the leader's remapped odometry too."""
    return tuple((f"/{r.name}/{key}", target) for r in topology.robots for key, target in r.remaps)


def external_topics(topology: Topology, robots: set[str] | None = None) -> dict[str, tuple[str, str]]:
    """The odometry topic of every external-driver robot (of ``robots``): topic -> (robot, what)."""
    return {r.topic(topics.ODOM): (r.name, "odometry") for r in topology.robots
            if r.driver is Driver.EXTERNAL and (robots is None or r.name in robots)}


def plan_nodes(topology: Topology, robots: set[str] | None = None) -> list[NodeLaunch]:
    """The nodes of ``topology`` (only those of ``robots`` when given)."""
    out: list[NodeLaunch] = []
    remaps = remap_rules(topology)
    filtered = filtered_robots(topology)
    depth = hop_depths(topology.edges, topology.leader.name)  # once, not per robot
    for robot in topology.robots:
        if robots is not None and robot.name not in robots:
            continue
        wheel = {"wheel_radius_m": robot.wheel.radius_m, "half_track_m": robot.wheel.half_track_m}
        x, y, th = robot.initial_pose
        stamped = robot.cmd_vel_stamped
        command = {"cmd_vel_stamped": stamped}
        sim = {
            "cmd_vel_stamped": stamped,
            **wheel,
            "max_wheel_speed_rad_s": robot.wheel.max_wheel_speed_rad_s,
            "slip_left": robot.slip[0],
            "slip_right": robot.slip[1],
            "slip_ramp": [] if robot.slip_ramp is None else [
                robot.slip_ramp.left, robot.slip_ramp.right, robot.slip_ramp.start_s,
                robot.slip_ramp.duration_s],
            "slip_patches": [v for p in topology.slip_patches for v in (*p.x, *p.y, p.left, p.right)],
            "pose_noise_m": robot.sensing.pose_noise_m,
            "heading_noise_rad": robot.sensing.heading_noise_rad,
            "measurement_delay_s": robot.sensing.delay_s,
            "stamp_measurement": robot.sensing.stamp_measurement,
            "noise_seed": robot.sensing.seed,
            "rate_hz": topology.rate_hz,
            "initial_x_m": x,
            "initial_y_m": y,
            "initial_theta_rad": th,
        }
        if robot.driver is Driver.SIM:
            out.append(_launch(params.SIM_ROBOT, robot.name, sim))
        if robot.name in filtered:
            out.append(_launch(params.SAFETY_FILTER, robot.name, {
                **dict(topology.safety or ()), **wheel, **command,
                "robots": [n for n in filtered if n != robot.name],
                "uncooperative": [r.name for r in topology.robots if r.name not in filtered],
                "frame_robot": topology.leader.name,
            }))
        if robot.role is Role.LEADER:
            if robot.reference is not None:
                ref = robot.reference
                prof = ref.profile
                rx, ry, rth = ref.initial_pose
                out.append(_launch(params.REFERENCE_ROBOT, robot.name, {
                    "rate_hz": topology.rate_hz, "profile": prof.kind.value,
                    "v_amp": prof.v_amp, "v_freq": prof.v_freq, "v_offset": prof.v_offset,
                    "w_amp": prof.w_amp, "w_freq": prof.w_freq, "w_offset": prof.w_offset,
                    "initial_x_m": rx, "initial_y_m": ry, "initial_theta_rad": rth,
                }))
            out.append(_launch(params.LEADER_CONTROLLER, robot.name,
                               {**wheel, **robot.controller_overrides, **command,
                                **_latency(robot), **_own_limits(robot),
                                **_slip_map(topology, robot.name)}))
        else:
            assert robot.offset is not None
            leader = topology.leader.name
            out.append(_launch(params.OBSERVER, robot.name, {
                **dict(topology.observer),
                "rate_hz": topology.rate_hz,
                "neighbours": list(topology.in_neighbours(robot.name)),
                "upstream": list(topology.upstream(robot.name, depth)),
                **_leader_limits(topology),
                "leader": leader if topology.pinned(robot.name) else "",
                "leader_pose_latency_s": topology.leader.sensing.latency_s,
                "leader_pose_stamped_at_measurement": topology.leader.sensing.stamp_measurement,
                **links.parameters({j: f for (j, i), f in topology.links if i == robot.name}),
            }))
            out.append(_launch(params.FOLLOWER, robot.name, {
                **wheel, **robot.controller_overrides, **command,
                "offset_x_m": robot.offset[0], "offset_y_m": robot.offset[1],
                "safety_filtered": robot.name in filtered_robots(topology),
                **_latency(robot), **_own_limits(robot),
                **_slip_map(topology, robot.name),
            }))
    # a filtered robot's controller commands the filter, which commands the plant (the first
    # matching rule wins, so this one goes before the swarm's)
    nominal = {name: ((topics.qualified(name, topics.CMD_VEL),
                       topics.qualified(name, topics.CMD_VEL_NOMINAL)),) for name in filtered}
    return [NodeLaunch(n.kind, n.robot, n.parameters,
                       nominal[n.robot] + remaps if n.kind in CONTROLLERS and n.robot in nominal
                       else remaps) for n in out]


CONTROLLERS = (params.LEADER_CONTROLLER, params.FOLLOWER)


def _identifies(robot: Any) -> bool:
    """Whether the robot's controller runs the slip identifier (it then says its uncertainty)."""
    node = params.LEADER_CONTROLLER if robot.role is Role.LEADER else params.FOLLOWER
    return params.identifier_gains({**params.node_defaults(node),
                                    **robot.controller_overrides}) is not None


def _own_limits(robot: Any, prefix: str = "") -> dict[str, float]:
    """What a robot's wheels allow, r u_max and r u_max / R (its controller's plausibility of
    its odometry; with ``prefix`` "leader_", an observer's of the leader's samples)."""
    top = robot.wheel.radius_m * robot.wheel.max_wheel_speed_rad_s
    return {f"{prefix}max_speed_m_s": top,
            f"{prefix}max_turn_rate_rad_s": top / robot.wheel.half_track_m}


def _slip_map(topology: Topology, name: str) -> dict[str, Any]:
    """A controller's slip map parameters (none without the topology's ``slip_map``): the grid,
    the robots it hears (every in-neighbour, the leader included), and the saved map."""
    grid = topology.slip_map
    if grid is None:
        return {}
    return {"slip_map_cell_m": grid.cell_m, "slip_map_bounds": [*grid.x_m, *grid.y_m],
            "slip_map_period_s": grid.period_s, "slip_map_latency_s": grid.latency_s,
            "slip_map_drift_per_s": grid.drift_per_s,
            "slip_map_neighbours": [j for j, i in topology.edges if i == name],
            "slip_map_file": topology.slip_map_file}


def _leader_limits(topology: Topology) -> dict[str, float]:
    """What the leader's wheels allow (an observer's plausibility of a sample)."""
    return _own_limits(topology.leader, "leader_")


def _latency(robot: Any) -> dict[str, Any]:
    """What a robot's controllers know of its pose source's latency (the topology's sensing)."""
    return {"pose_latency_s": robot.sensing.latency_s,
            "pose_stamped_at_measurement": robot.sensing.stamp_measurement}


def with_parameter(launches: list[NodeLaunch], spec: str) -> list[NodeLaunch]:
    """``launches`` with ``ROBOT:NAME=VALUE`` set on each node of ROBOT that declares NAME
    (whether the plan set it or left it at its default). A spec that no node takes is an
    error (ValueError, one line): a parameter that silently changes nothing is a lost setting."""
    robot, _, assignment = spec.partition(":")
    key, _, text = assignment.partition("=")
    if not robot or not key or not text:
        raise ValueError(f"--param {spec!r}: expected ROBOT:NAME=VALUE")
    out, taken = [], False
    for n in launches:
        default = params.node_defaults(n.kind).get(key) if n.robot == robot else None
        if default is None:
            out.append(n)
            continue
        try:
            value: Any = type(default)(text) if not isinstance(default, bool) else \
                {"true": True, "false": False}[text.lower()]
        except (ValueError, KeyError):
            raise ValueError(f"--param {spec!r}: {key} of {n.kind} takes a "
                             f"{type(default).__name__}, not {text!r}") from None
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            value = float(value)
        out.append(NodeLaunch(n.kind, n.robot, tuple(sorted(
            {**dict(n.parameters), key: value}.items())), n.remaps))
        taken = True
    if not taken:
        raise ValueError(f"--param {spec!r}: no node of {robot!r} here declares {key!r}")
    return out


def filtered_robots(topology: Topology) -> list[str]:
    """The robots whose commands pass a safety filter: every simulated follower when the topology
    has a ``safety:`` section. The leader keeps to its reference (the formation's), and it and any
    external driver's robot are avoided by the filtered robots alone."""
    if topology.safety is None:
        return []
    return [r.name for r in topology.robots if r.driver is Driver.SIM and r.role is Role.FOLLOWER]


def _launch(kind: str, robot: str, values: dict[str, Any]) -> NodeLaunch:
    known = params.node_defaults(kind)
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"plan for {kind} sets undeclared parameters {unknown}")
    # an empty array is left to the node's typed default (a ROS parameter cannot be an untyped [])
    coerced = {k: ([float(x) for x in v] if isinstance(v, (list, tuple)) and v
                   and not isinstance(v[0], str) else list(v) if isinstance(v, (list, tuple))
                   else float(v) if isinstance(known[k], (int, float))
                   and not isinstance(known[k], bool) and not isinstance(v, bool) else v)
               for k, v in values.items() if not (isinstance(v, (list, tuple)) and not v)}
    coerced["use_sim_time"] = True
    return NodeLaunch(kind, robot, tuple(sorted(coerced.items())))


def recorded_topics(
    topology: Topology, robots: set[str] | None = None, with_clock: bool = True
) -> dict[str, str]:
    """Every topic a run of ``topology`` (its ``robots`` part) publishes, with its type: what the
    recorder expects from the start. Topics of robots hosted elsewhere are recorded as they
    appear."""
    out = {topics.CLOCK: "rosgraph_msgs/msg/Clock"} if with_clock else {}
    for robot in topology.robots:
        if robots is not None and robot.name not in robots:
            continue
        name = robot.name
        out[robot.topic(topics.ODOM)] = topics.ODOM_TYPE
        if robot.driver is Driver.SIM:
            out[topics.TF] = topics.TF_TYPE  # world -> <robot>/odom -> <robot>/base_link
            out[topics.qualified(name, topics.SLIP_TRUE)] = topics.VECTOR_TYPE
            out[topics.qualified(name, topics.WHEEL_ODOM)] = topics.ODOM_TYPE
            sensing = robot.sensing
            if sensing.pose_noise_m or sensing.heading_noise_rad or sensing.delay_s:
                out[topics.qualified(name, topics.GROUND_TRUTH)] = topics.ODOM_TYPE
        out[robot.topic(topics.CMD_VEL)] = topics.cmd_vel_type(robot.cmd_vel_stamped)
        out[topics.qualified(name, topics.SLIP_ESTIMATE)] = topics.VECTOR_TYPE
        # on event (something refused): declared so that every recorder of the run has them
        out[topics.qualified(name, topics.REFUSED_ODOMETRY)] = topics.VECTOR_TYPE
        if robot.role is Role.FOLLOWER:
            out[topics.qualified(name, topics.REFUSED_ESTIMATES)] = topics.VECTOR_TYPE
        if _identifies(robot):
            out[topics.qualified(name, topics.SLIP_UNCERTAINTY)] = topics.VECTOR_TYPE
            out[topics.qualified(name, topics.POSE_NOISE)] = topics.VECTOR_TYPE
            if topology.slip_map is not None:
                out[topics.qualified(name, topics.SLIP_MAP)] = topics.SLIP_MAP_TYPE
                out[topics.qualified(name, topics.REFUSED_MAPS)] = topics.VECTOR_TYPE
        if robot.role is Role.LEADER:
            out[topics.qualified(name, topics.TRACKING_ERROR)] = topics.VECTOR_TYPE
            if robot.reference is not None:
                out[topics.qualified(name, topics.REFERENCE)] = topics.ODOM_TYPE
        else:
            out[topics.qualified(name, topics.LEADER_ESTIMATE)] = topics.ESTIMATE_TYPE
            out[topics.qualified(name, topics.FORMATION_ERROR)] = topics.VECTOR_TYPE
            out[topics.qualified(name, topics.FORMATION_OFFSET)] = topics.VECTOR_TYPE
        if name in filtered_robots(topology):
            out[topics.qualified(name, topics.CMD_VEL_NOMINAL)] = topics.cmd_vel_type(
                robot.cmd_vel_stamped)
            out[topics.qualified(name, topics.SAFETY)] = topics.VECTOR_TYPE
    return out
