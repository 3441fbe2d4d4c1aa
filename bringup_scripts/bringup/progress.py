"""What a run says as it goes: the progress line's formation error (:class:`Progress`), and the
WARN diagnostics a degraded run writes into its bag (:func:`diagnostic`)."""
from __future__ import annotations

import math

from formation_core.topology import Topology
from swarm_ros import convert, topics


OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


def diagnostic(name: str, robot: str, text: str, stamp_ns: int,
               values: dict[str, str], level: int = WARN) -> bytes:
    """One DiagnosticStatus (a WARN unless ``level``) in a DiagnosticArray stamped ``stamp_ns``,
    serialized (CDR)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    array = DiagnosticArray()
    array.header.stamp.sec, array.header.stamp.nanosec = divmod(stamp_ns, convert.NS_PER_S)
    array.status = [DiagnosticStatus(level=bytes([level]), name=name, message=text,
                                     hardware_id=robot,
                                     values=[KeyValue(key=k, value=v) for k, v in values.items()])]
    return serialize_message(array)


class Progress:
    """The current pooled formation error for the progress line (latest raw messages, decoded
    once a second)."""

    def __init__(self, topology: Topology, hosted: list[str]) -> None:
        self.leader = topology.leader.name
        self.followers = [r.name for r in topology.followers if r.name in hosted]
        self._odom = {r.name: r.topic(topics.ODOM) for r in topology.robots}
        self._latest: dict[str, bytes] = {}
        self._watch = {self._odom[self.leader]} | {self._odom[f] for f in self.followers} | {
            topics.qualified(f, topics.FORMATION_OFFSET) for f in self.followers}

    def heard(self, topic: str, data: bytes) -> None:
        if topic in self._watch:
            self._latest[topic] = data

    def describe(self) -> str:
        from geometry_msgs.msg import Vector3Stamped
        from nav_msgs.msg import Odometry
        from rclpy.serialization import deserialize_message

        lead = self._latest.get(self._odom[self.leader])
        if lead is None or not self.followers:
            return ""
        p0 = deserialize_message(lead, Odometry).pose.pose.position
        errors = []
        for f in self.followers:
            odom = self._latest.get(self._odom[f])
            off = self._latest.get(topics.qualified(f, topics.FORMATION_OFFSET))
            if odom is None or off is None:
                continue
            p = deserialize_message(odom, Odometry).pose.pose.position
            d = deserialize_message(off, Vector3Stamped).vector
            errors.append(math.hypot(p0.x + d.x - p.x, p0.y + d.y - p.y))
        if not errors:
            return ""
        return f"   formation error {math.sqrt(sum(e * e for e in errors) / len(errors)):.3f} m"

