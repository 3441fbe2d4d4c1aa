"""What a node refused of its inputs, said and counted (issue 26; docs/observer.md).

:class:`Counts` publishes a node's counts of refused inputs (geometry_msgs/Vector3Stamped, raw
CDR) on the answers where one rose, at most once an answer, so a flood of bad input is not
echoed message for message. :class:`OwnOdometry` is a controller's check of its own robot's
odometry (``formation_core.plausibility``) with its saying and its ``refused_odometry`` count.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.qos import QoSProfile

from formation_core.plausibility import OdometryCheck, OdometrySample
from swarm_ros import convert, params, topics
from swarm_ros.runtime import Throttle


class Counts:
    """A topic of counts (up to three: x, y, z), published when they changed."""

    def __init__(self, node: Any, topic: str, qos: QoSProfile) -> None:
        self._pub = node.create_publisher(Vector3Stamped, topic, qos)
        self._last: tuple[int, ...] | None = None

    def publish(self, t_ns: int, counts: Sequence[int]) -> None:
        """Publish ``counts`` stamped ``t_ns`` if they differ from the last published (at first:
        from none refused)."""
        now = tuple(counts)
        if now == (self._last or (0,) * len(now)):
            return
        self._last = now
        self._pub.publish(convert.vector3_cdr(t_ns, now))


class OwnOdometry:
    """A controller's check of its own odometry: :meth:`refused` says why one is refused (and
    says it, throttled, with the count); :meth:`publish` counts on ``refused_odometry``."""

    def __init__(self, node: Any, p: dict, qos: QoSProfile) -> None:
        self._check = OdometryCheck(params.motion_limits(p))  # what the robot can do
        self._say = Throttle(node.get_logger().warning)
        self._counts = Counts(node, topics.REFUSED_ODOMETRY, qos)

    @property
    def count(self) -> int:
        return self._say.count

    def refused(self, t_s: float, pose: Any, v: float, w: float) -> bool:
        problem = self._check.problem(OdometrySample(t_s, tuple(pose), v, w))
        if problem is not None:
            self._say(f"refusing an odometry stamped {t_s:.3f} s: {problem}")
        return problem is not None

    def publish(self, t_ns: int) -> None:
        self._counts.publish(t_ns, (self._say.count,))
