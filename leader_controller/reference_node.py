"""``reference_robot``: the virtual reference robot R_r, publishing ``reference`` on sim time.

Integrates the velocity profile given by parameters (the paper's Part 1 profile by default) on every
``/clock`` tick and publishes nav_msgs/Odometry (pose; twist = v_r, omega_r) at ``rate_hz``.
A tick with an invalid stamp, or more than a second ahead of the last one, is a glitch: ignored and
said (throttled); a backwards tick is ignored.
"""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from formation_core.profiles import ProfileKind, VelocityProfile, integrate_reference
from swarm_ros import convert, params, ticks, topics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin


class ReferenceRobot(Node):
    def __init__(self, clock_hub: ticks.ClockHub | None = None, qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__(params.REFERENCE_ROBOT, **kwargs)
        p = params.declare(self, params.REFERENCE_ROBOT)
        self._profile = VelocityProfile(
            ProfileKind(p["profile"]),
            **{k: p[k] for k in ("v_amp", "v_freq", "v_offset", "w_amp", "w_freq", "w_offset")},
        )
        self._pose = np.array([p["initial_x_m"], p["initial_y_m"], p["initial_theta_rad"]])
        # the profile's time is the clock's less _origin_ns (from_first_tick: the first tick's)
        self._origin_ns: int | None = None if p["from_first_tick"] else 0
        self._t_ns = -1 if p["from_first_tick"] else 0
        self._period_ns = convert.period_ns(p["rate_hz"])
        self._next_ns = 0
        self._frame = p["world_frame"]
        robot = self.get_namespace().strip("/")
        self._child = f"{robot}/reference" if robot else "reference"
        self._warn = Throttle(self.get_logger().warning)
        self._pub = self.create_publisher(Odometry, topics.REFERENCE, qos.state)
        ticks.subscribe(self, self._on_clock, clock_hub, qos.clock_ticks)

    def _on_clock(self, msg: Clock) -> None:
        problem = convert.clock_problem(msg.clock, self._t_ns)
        if problem is not None:  # integrating up to it would take hours of 1 ms substeps
            self._warn(f"ignoring a /clock tick: {problem}")
            return
        now_ns = convert.stamp_ns(msg.clock)
        if self._origin_ns is None:
            self._origin_ns = self._t_ns = self._next_ns = now_ns
        if now_ns < self._t_ns:
            return
        origin = self._origin_ns
        self._pose = integrate_reference(
            self._pose, self._profile, (self._t_ns - origin) / convert.NS_PER_S,
            (now_ns - origin) / convert.NS_PER_S
        )
        self._t_ns = now_ns
        if now_ns >= self._next_ns:
            v, w, _, _ = self._profile.evaluate((now_ns - origin) / convert.NS_PER_S)
            self._pub.publish(convert.odometry_cdr(now_ns, self._pose, v, w, self._frame,
                                                   self._child))
            self._next_ns = (now_ns // self._period_ns + 1) * self._period_ns  # next multiple


def main(args: list[str] | None = None) -> None:
    spin(ReferenceRobot, args, qos=DEFAULT_QOS)
