"""What a controller says of its slip identifier: ``slip_uncertainty`` ten times a second and
``pose_noise`` once a second of the swarm's clock (geometry_msgs/Vector3Stamped, raw CDR, each
stamped with the answer it follows; docs/guide.md). Not at every answer: each message a tick
costs every robot tens of microseconds, and the uncertainty changes slowly.

- ``slip_uncertainty``: x, y = the 1-sigma of the left and right slip estimate (the identifier's
  filter, formation_core.adaptation.slip_uncertainty); z = the share of the identifier's gain in
  use, in [0, 1] (0: the evidence is too weak to learn from, a robot at rest).
- ``pose_noise``: x = the pose source's position noise [m], y = its heading noise [rad] (1-sigma,
  estimated online from the pose increments unless declared); z = 1 declared, 0 estimated.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from rclpy.qos import QoSProfile

from formation_core.adaptation import IdentifierGains, SlipEvidence, confidence, noise_variance, \
    slip_uncertainty
from swarm_ros import convert, topics

UNCERTAINTY_PERIOD_NS = convert.NS_PER_S // 10  # slip_uncertainty: 10 Hz of the swarm's clock
NOISE_PERIOD_NS = convert.NS_PER_S  # pose_noise: 1 Hz


class IdentifierTopics:
    """The two publishers of a controller whose identifier runs (none when it is off)."""

    def __init__(self, node: Node, gains: IdentifierGains | None, qos: QoSProfile) -> None:
        self._gains = gains
        self._uncertainty = self._noise = None
        self._next_ns = self._next_noise_ns = 0
        if gains is not None:
            self._uncertainty = node.create_publisher(Vector3Stamped, topics.SLIP_UNCERTAINTY, qos)
            self._noise = node.create_publisher(Vector3Stamped, topics.POSE_NOISE, qos)

    def publish(self, t_ns: int, evidence: SlipEvidence | None) -> None:
        """Say the identifier's state after a step answered at ``t_ns``."""
        if self._gains is None or evidence is None or self._uncertainty is None:
            return
        if t_ns >= self._next_ns or t_ns < self._next_ns - UNCERTAINTY_PERIOD_NS:
            sigma = slip_uncertainty(evidence)
            share = float(np.min(confidence(evidence, self._gains))) * self._gains.gain
            self._uncertainty.publish(convert.vector3_cdr(t_ns, (sigma[0], sigma[1], share)))
            self._next_ns = (t_ns // UNCERTAINTY_PERIOD_NS + 1) * UNCERTAINTY_PERIOD_NS
        if (t_ns >= self._next_noise_ns or t_ns < self._next_noise_ns - NOISE_PERIOD_NS) \
                and self._noise is not None:
            path, turn = np.sqrt(noise_variance(evidence, self._gains))
            declared = self._gains.pose_noise_m > 0.0 or self._gains.heading_noise_rad > 0.0
            self._noise.publish(convert.vector3_cdr(t_ns, (path, turn, 1.0 if declared else 0.0)))
            self._next_noise_ns = (t_ns // NOISE_PERIOD_NS + 1) * NOISE_PERIOD_NS
