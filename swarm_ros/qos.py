"""QoS profiles of the swarm's topics (one place)."""
from __future__ import annotations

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
