"""Parameter defaults (from ``defaults.yaml``), their declaration on nodes, and the mapping from
node parameters to the laws' plain values (the laws know no parameter names)."""
from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from formation_core.adaptation import IdentifierGains
from formation_core.follower import FollowerGains, FollowerMode, OffsetFrame
from formation_core.kinematics import ConstantSlip
from formation_core.leader import LeaderGains, LeaderMode
from formation_core.observer import ObserverGains, ObserverMode
from formation_core.plausibility import MotionLimits
from formation_core.safety import SafetyError, SafetyParams
from formation_core.scenario import ModelError, RobotConfig, SwarmConfig
from formation_core.slip import VaryingSlip
from formation_core.slipmap import MapGrid
from formation_core.topology import Driver, RobotSpec, Role, Sensing, Topology

DEFAULTS_FILE = Path(__file__).with_name("defaults.yaml")

# Node kinds, as named in defaults.yaml (``/**/<kind>``) and used as node names.
SIM_ROBOT = "sim_robot"
REFERENCE_ROBOT = "reference_robot"
LEADER_CONTROLLER = "leader_controller"
OBSERVER = "observer_node"
FOLLOWER = "follower_node"
SAFETY_FILTER = "safety_filter"

# Physical constants of a robot: read-only once the node runs.
READ_ONLY = frozenset({"wheel_radius_m", "half_track_m", "world_frame", "cmd_vel_stamped"})


@functools.lru_cache(maxsize=1)
def _load() -> dict[str, dict[str, Any]]:
    raw = yaml.load(DEFAULTS_FILE.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    return {key.split("/")[-1]: dict(value["ros__parameters"]) for key, value in raw.items()}


def node_defaults(kind: str) -> dict[str, Any]:
    """Default parameters of a node kind (a fresh copy)."""
    return dict(_load().get(kind, {}))


# Array parameters whose default is empty: their ROS type (an empty list has none of its own).
STRING_ARRAYS = frozenset({"neighbours", "upstream", "link_sources", "robots", "uncooperative",
                           "slip_map_neighbours"})


def declare(node: Any, kind: str) -> dict[str, Any]:
    """Declare every default parameter of ``kind`` on ``node``; return their current values
    (array parameters as lists, empty when not set)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    values = {}
    for name, default in node_defaults(kind).items():
        descriptor = ParameterDescriptor(
            description=f"see {DEFAULTS_FILE.name}", read_only=name in READ_ONLY
        )
        if isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        if isinstance(default, list) and not default:  # typed, valueless until set
            default = (Parameter.Type.STRING_ARRAY if name in STRING_ARRAYS
                       else Parameter.Type.DOUBLE_ARRAY)
        value = node.declare_parameter(name, default, descriptor).value
        values[name] = list(value) if isinstance(default, Parameter.Type) and value is not None \
            else ([] if value is None else value)
    return values


# -- node parameters -> the laws' values ----------------------------------------------------


def leader_gains(p: Mapping[str, Any]) -> LeaderGains:
    """The leader law's gains from ``leader_controller`` parameters."""
    return LeaderGains(
        k0=float(p["k0"]), k10=float(p["k10"]), k20=float(p["k20"]),
        adaptation_gain=(float(p["adaptation_gain_left"]), float(p["adaptation_gain_right"])),
        slip_bounds=(float(p["slip_min"]), float(p["slip_max"])),
        reverse_smoothing_m_s=float(p["reverse_smoothing_m_s"]),
    )


def follower_gains(p: Mapping[str, Any]) -> FollowerGains:
    """The follower law's gains from ``follower_node`` parameters."""
    return FollowerGains(
        k1=float(p["k1"]), k2=float(p["k2"]), k3=float(p["k3"]),
        adaptation_gain=(float(p["adaptation_gain_left"]), float(p["adaptation_gain_right"])),
        slip_bounds=(float(p["slip_min"]), float(p["slip_max"])), k3_min=float(p["k3_min"]),
    )


def identifier_gains(p: Mapping[str, Any]) -> IdentifierGains | None:
    """The slip identifier's gains from a controller's parameters (None: identification off)."""
    if float(p["identification_gain"]) == 0.0:
        return None
    return IdentifierGains(float(p["identification_gain"]),
                           float(p["identification_slip_drift_per_s"]),
                           float(p["identification_confidence"]),
                           float(p["pose_source_noise_m"]), float(p["pose_source_heading_noise_rad"]),
                           float(p["identification_noise_time_s"]))


def map_grid(p: Mapping[str, Any]) -> MapGrid | None:
    """A controller's slip map grid from its parameters (None: no map)."""
    if not float(p["slip_map_cell_m"]) > 0.0:
        return None
    bounds = [float(v) for v in p["slip_map_bounds"]]
    if len(bounds) != 4:
        raise ValueError(f"slip_map_bounds must be [x0, x1, y0, y1], got {bounds}")
    return MapGrid(float(p["slip_map_cell_m"]), (bounds[0], bounds[1]), (bounds[2], bounds[3]),
                   float(p["slip_map_period_s"]), float(p["slip_map_latency_s"]),
                   float(p["slip_map_drift_per_s"]))


def motion_limits(p: Mapping[str, Any]) -> MotionLimits:
    """What a controller's own robot can do (its odometry's plausibility), from its parameters."""
    return MotionLimits(float(p["max_speed_m_s"]), float(p["max_turn_rate_rad_s"]),
                        tolerance_m=float(p["odometry_tolerance_m"]),
                        tolerance_rad=float(p["odometry_tolerance_rad"]),
                        restart_s=float(p["odometry_restart_s"]))


def observer_gains(p: Mapping[str, Any]) -> ObserverGains:
    """The observer's gains from ``observer_node`` parameters."""
    return ObserverGains(float(p["theta"]), float(p["alpha1"]), float(p["beta1"]),
                         float(p["alpha2"]), float(p["beta2"]))


# node parameters the bringup sets from the topology itself (an override in a file would be
# silently replaced): per node kind of a topology file, what the file gives instead
SET_BY_TOPOLOGY: Mapping[str, Mapping[str, str]] = {
    "observer": {"rate_hz": "the top-level rate_hz", "neighbours": "edges", "leader": "edges",
                 "upstream": "edges", "leader_max_speed_m_s": "the leader's wheel",
                 "leader_max_turn_rate_rad_s": "the leader's wheel",
                 "leader_pose_latency_s": "the leader's sensing.latency_s",
                 "leader_pose_stamped_at_measurement": "the leader's sensing.stamp"},
    "follower": {"offset_x_m": "the robot's offset", "offset_y_m": "the robot's offset",
                 "safety_filtered": "the safety section",
                 "slip_map_cell_m": "the slip_map section", "slip_map_bounds": "the slip_map section",
                 "slip_map_period_s": "the slip_map section",
                 "slip_map_latency_s": "the slip_map section",
                 "slip_map_drift_per_s": "the slip_map section",
                 "slip_map_neighbours": "edges", "slip_map_file": "swarm run --slip-map",
                 "max_speed_m_s": "the robot's wheel", "max_turn_rate_rad_s": "the robot's wheel",
                 "pose_latency_s": "the robot's sensing.latency_s",
                 "pose_stamped_at_measurement": "the robot's sensing.stamp"},
    "leader": {"slip_map_cell_m": "the slip_map section", "slip_map_bounds": "the slip_map section",
               "slip_map_period_s": "the slip_map section",
               "slip_map_latency_s": "the slip_map section",
               "slip_map_drift_per_s": "the slip_map section",
               "slip_map_neighbours": "edges", "slip_map_file": "swarm run --slip-map",
               "max_speed_m_s": "the robot's wheel", "max_turn_rate_rad_s": "the robot's wheel",
               "pose_latency_s": "the robot's sensing.latency_s",
               "pose_stamped_at_measurement": "the robot's sensing.stamp"},
}
SAFETY_LIVE = ("min_separation_m", "lookahead_m", "gamma", "sensing_radius_m", "keep_right")
# safety_filter parameters the topology sets (an override in a file's ``safety:`` would be replaced)
SAFETY_SET_BY_TOPOLOGY = {
    "robots": "the topology's filtered robots",
    "uncooperative": "the topology's robots without a filter",
    "frame_robot": "the topology's leader",
    "wheel_radius_m": "the robot's wheel",
    "half_track_m": "the robot's wheel",
    "cmd_vel_stamped": "the robot's command type",
}


def swarm_config(
    topology: Topology, node_defaults: Mapping[str, Mapping[str, Any]]
) -> SwarmConfig:
    """A model of ``topology`` with every parameter as its nodes would have it.

    ``node_defaults`` maps ``leader``, ``follower`` and ``observer`` to their parameter defaults
    (the topology's overrides are applied on top, as the bringup does for the nodes).
    """
    _refuse_what_the_model_lacks(topology)
    robots = []
    observer_params = {**node_defaults["observer"], **dict(topology.observer)}
    for r in topology.robots:
        kind = r.role.value
        params = {**node_defaults[kind], **r.controller_overrides}
        common: dict[str, Any] = dict(
            name=r.name, role=r.role, initial_pose=r.initial_pose, geometry=r.wheel,
            slip=slip_of(r, topology), zoh_compensation=bool(params["zoh_compensation"]),
            initial_slip_estimate=float(params["initial_slip_estimate"]),
            identifier=identifier_gains(params),
        )
        if r.role is Role.LEADER:
            robots.append(RobotConfig(**common, leader_gains=leader_gains(params),
                                      leader_mode=LeaderMode(params["mode"])))
        else:
            assert r.offset is not None
            robots.append(RobotConfig(
                **common, follower_gains=follower_gains(params),
                follower_mode=FollowerMode(params["mode"]), offset=r.offset,
                adaptation_max_error_m=float(params["adaptation_max_error_m"]),
                offset_frame=OffsetFrame(params["offset_frame"]),
                observer_gains=observer_gains(observer_params),
                leader_weight=float(observer_params["leader_weight"]),
                observer_mode=ObserverMode(observer_params["mode"]),
            ))
    ref = topology.leader.reference
    return SwarmConfig(
        tuple(robots), topology.edges, ref.profile if ref else None,
        ref.initial_pose if ref else topology.leader.initial_pose, topology.rate_hz,
        slip_map=topology.slip_map,
    )


def slip_of(robot: RobotSpec, topology: Topology) -> ConstantSlip | VaryingSlip:
    """The robot's true slip as the sim has it: constant, or with its ramp and the topology's
    patches (the numpy model integrates either; the batch core takes constant slip only)."""
    if robot.slip_ramp is None and not topology.slip_patches:
        return ConstantSlip(*robot.slip)
    ramp = robot.slip_ramp
    return VaryingSlip(*robot.slip,
                       None if ramp is None else (ramp.left, ramp.right, ramp.start_s,
                                                  ramp.duration_s),
                       tuple((*p.x, *p.y, p.left, p.right) for p in topology.slip_patches))


def _refuse_what_the_model_lacks(topology: Topology) -> None:
    """One ModelError for what the model would otherwise drop: sensing faults (pose noise, a
    late pose), link faults (loss, latency, outages) and external drivers."""
    lacks = []
    noisy = [r.name for r in topology.robots if r.sensing != Sensing()]
    if noisy:
        lacks.append(f"sensing faults of {', '.join(noisy)}")
    if topology.links:
        lacks.append(f"faults of {len(topology.links)} link(s)")
    if float(dict(topology.observer).get("faulty_neighbours", 0)) > 0:
        lacks.append("the resilient observer (observer.faulty_neighbours)")
    external = [r.name for r in topology.robots if r.driver is not Driver.SIM]
    if external:
        lacks.append(f"the external driver(s) of {', '.join(external)}")
    if lacks:
        raise ModelError(f"{topology.name}: the numpy model cannot simulate {'; '.join(lacks)}: "
                         "run it through the graph (swarm run)")


def safety_params(p: Mapping[str, Any], rate_hz: float | None = None) -> SafetyParams:
    """The safety filter's parameters from ``safety_filter`` parameters (the filter's own keys;
    others ignored, missing ones at the law's defaults); with ``rate_hz``, also
    ``gamma <= rate_hz`` (gamma dt <= 1, which the discrete-time guarantee needs)."""
    out = SafetyParams(**{k: p[k] for k in SAFETY_LIVE if k in p})
    if rate_hz is not None:
        out.check_rate(rate_hz)
    return out


def check_safety_overrides(overrides: Iterable[tuple[str, Any]], rate_hz: float) -> SafetyParams:
    """Validate a topology's ``safety:`` overrides (names and types already checked against the
    defaults): no topology-set parameter, sane values. Raises one :class:`SafetyError`."""
    values = dict(overrides)
    for key in values:
        if key in SAFETY_SET_BY_TOPOLOGY:
            raise SafetyError(f"{key}: set by the topology ({SAFETY_SET_BY_TOPOLOGY[key]})")
    return safety_params(values, rate_hz)
