"""A swarm scenario as the numpy model and the batch run it: its robots, who hears whom, the reference.

:class:`SwarmConfig` is what :func:`formation_core.swarm_model.simulate_swarm` (one run) and
:mod:`formation_core.batch` (many runs, one tick over a batch axis) take; ``swarm_ros.params``
builds it from a topology with every parameter as the nodes would have it, and refuses with
:class:`ModelError` what the model does not simulate.
"""
from __future__ import annotations

from dataclasses import dataclass

from formation_core.adaptation import IdentifierGains
from formation_core.follower import FollowerGains, FollowerMode, OffsetFrame
from formation_core.kinematics import SlipField, WheelGeometry
from formation_core.leader import LeaderGains, LeaderMode
from formation_core.observer import ObserverGains, ObserverMode
from formation_core.profiles import VelocityProfile
from formation_core.slipmap import MapGrid, SlipMap
from formation_core.topology import Role


class BatchError(ValueError):
    """A scenario or per-run parameter the batch core cannot take; one line."""


class ModelError(ValueError):
    """A swarm the numpy model cannot simulate (it refuses, rather than drop what it lacks)."""


@dataclass(frozen=True)
class RobotConfig:
    """One robot of the model; ``leader_*`` or ``follower_*``/``observer_*`` apply by role."""

    name: str
    role: Role
    initial_pose: tuple[float, float, float]
    geometry: WheelGeometry
    slip: SlipField
    zoh_compensation: bool = True
    initial_slip_estimate: float = 1.0
    leader_gains: LeaderGains | None = None
    leader_mode: LeaderMode = LeaderMode.ADAPTIVE
    follower_gains: FollowerGains | None = None
    follower_mode: FollowerMode = FollowerMode.ADAPTIVE
    adaptation_max_error_m: float = 0.0  # the follower's dead zone (0: none)
    identifier: IdentifierGains | None = None  # slip identification from motion (None: off)
    offset: tuple[float, float] = (0.0, 0.0)
    offset_frame: OffsetFrame = OffsetFrame.WORLD
    observer_gains: ObserverGains | None = None
    leader_weight: float = 1.0  # a_i0 of a pinned observer
    observer_mode: ObserverMode = ObserverMode.ORDERED  # docs/observer.md


@dataclass(frozen=True)
class SwarmConfig:
    robots: tuple[RobotConfig, ...]
    edges: tuple[tuple[str, str], ...]  # (j, i): i hears j
    reference_profile: VelocityProfile | None
    reference_pose: tuple[float, float, float]
    rate_hz: float = 50.0
    plant_substep_s: float = 1e-3
    slip_map: MapGrid | None = None  # the robots keep and share a slip map (issue 28)
    slip_map_known: SlipMap | None = None  # what every robot's map starts with (a saved map)
