"""Parameter defaults (from ``defaults.yaml``) and their declaration on nodes."""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import yaml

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


def declare(node: Any, kind: str) -> dict[str, Any]:
    """Declare every default parameter of ``kind`` on ``node``; return their current values."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for name, default in node_defaults(kind).items():
        descriptor = ParameterDescriptor(
            description=f"see {DEFAULTS_FILE.name}", read_only=name in READ_ONLY
        )
        if isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        values[name] = node.declare_parameter(name, default, descriptor).value
    return values
