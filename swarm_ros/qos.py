"""QoS profiles of the swarm's topics (one place)."""
from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Odometry, commands, estimates: reliable so that recorded bags are complete, shallow so that a
# slow subscriber sees fresh data rather than a backlog.
STATE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# /clock as the simulation publishes it: reliable, so that the plants that integrate on every tick
# see every tick; rclpy's own time source subscribes best effort, which is compatible.
CLOCK_PUBLISHER = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE
)
CLOCK_TICKS = CLOCK_PUBLISHER


@dataclass(frozen=True)
class NodeQoS:
    """The QoS profiles a node is built with, passed into its constructor (as ros2/demos'
    ``talker_qos.py`` passes its profile in) rather than read from this module inside it.

    state: odometry, commands, estimates and telemetry, both ways.
    clock: /clock as the simulation clock publishes it.
    clock_ticks: a node's own /clock subscription (when its process has no clock hub).
    """

    state: QoSProfile = field(default_factory=lambda: STATE)
    clock: QoSProfile = field(default_factory=lambda: CLOCK_PUBLISHER)
    clock_ticks: QoSProfile = field(default_factory=lambda: CLOCK_TICKS)


DEFAULT = NodeQoS()  # today's profiles: what hosts and every node's main() pass
