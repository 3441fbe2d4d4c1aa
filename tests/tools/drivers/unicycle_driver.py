"""A user's driver for one slipping differential-drive robot, written from docs/drivers.md alone.

Plain rclpy and standard messages, nothing of this project: a unicycle whose wheels slip by
``--slip LEFT RIGHT`` (ground speed = wheel speed / slip), exact arcs, a 0.5 s command watchdog,
``nav_msgs/Odometry`` in ``world``. ``--kind`` says when it publishes, as real drivers differ:

- ``timer``: a ``create_timer`` on the swarm's /clock (use_sim_time), as ros2_control's
  controller manager does: each period, integrate with the latest command, publish;
- ``clock``: on every new /clock message, as a simulator stepped by the clock does;
- ``command``: a plant stepped by its commands: each command moves it one period (1/rate) and
  the pose is published at the time it reaches; while no command comes (at the start, after
  the watchdog) it publishes at 10 Hz on the clock;
- ``system``: a ``create_timer`` on system time (use_sim_time false), as hardware does.

    python tests/tools/drivers/unicycle_driver.py --ns f2 --kind timer --slip 1.3 1.2 \\
        --x -0.1 --y -0.3 --theta-deg 17
"""
from __future__ import annotations

import argparse
import math
import re
import sys

import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.exceptions import InvalidNamespaceException, InvalidTopicNameException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

KINDS = ("timer", "clock", "command", "system")
WATCHDOG_S = 0.5
IDLE_PERIOD_S = 0.1  # the command kind's odometry while no command comes


class UnicycleDriver(Node):
    def __init__(self, a: argparse.Namespace) -> None:
        super().__init__("unicycle_driver", namespace=a.ns, parameter_overrides=[
            Parameter("use_sim_time", value=a.kind != "system")])
        self.kind, self.slip, self.r, self.b = a.kind, a.slip, a.wheel_radius, a.half_track
        self.pose = [a.x, a.y, math.radians(a.theta_deg)]
        self.wheels = (0.0, 0.0)  # rad/s, as last commanded
        self.twist = (0.0, 0.0)  # (v [m/s], omega [rad/s]) over the last interval
        self.period_ns = round(1e9 / a.rate)
        self.t_ns: int | None = None  # time of self.pose
        self.sent_ns = -1  # stamp of the last odometry
        self.last_cmd_ns: int | None = None
        self.child = f"{a.ns}/base_link"
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Odometry, a.odom, qos)
        self.stamped = a.cmd_type == "twist_stamped"
        self.create_subscription(TwistStamped if self.stamped else Twist, a.cmd_vel, self.on_cmd, qos)
        if a.kind in ("timer", "system"):
            self.create_timer(self.period_ns / 1e9, lambda: self.step(self.now()))
        elif a.kind == "clock":
            self.create_subscription(Clock, "/clock", lambda m: self.step(
                m.clock.sec * 10**9 + m.clock.nanosec), QoSProfile(depth=10))
        else:
            self.create_timer(IDLE_PERIOD_S, self.on_idle)

    def now(self) -> int:
        return self.get_clock().now().nanoseconds

    def integrate(self, until_ns: int) -> None:
        """Move the pose to ``until_ns`` with the wheels held (the watchdog stops them)."""
        if self.t_ns is None or until_ns <= self.t_ns:
            self.t_ns = until_ns if self.t_ns is None else self.t_ns
            return
        if self.last_cmd_ns is not None and until_ns - self.last_cmd_ns > WATCHDOG_S * 1e9 \
                and self.wheels != (0.0, 0.0):
            self.integrate(self.last_cmd_ns + round(WATCHDOG_S * 1e9))
            self.wheels = (0.0, 0.0)
        left, right = (self.r * u / mu for u, mu in zip(self.wheels, self.slip, strict=True))
        v, w = (left + right) / 2, (right - left) / (2 * self.b)
        dt, (x, y, th) = (until_ns - self.t_ns) / 1e9, self.pose
        if abs(w) < 1e-9:
            x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
        else:
            x, y = x + v / w * (math.sin(th + w * dt) - math.sin(th)), \
                y - v / w * (math.cos(th + w * dt) - math.cos(th))
        self.pose, self.t_ns, self.twist = [x, y, th + w * dt], until_ns, (v, w)

    def step(self, now_ns: int) -> None:
        """timer, clock, system: integrate the period just gone, publish the pose of now."""
        if now_ns <= self.sent_ns:
            return  # a repeated /clock
        self.integrate(now_ns)
        self.publish()

    def on_cmd(self, msg: Twist | TwistStamped) -> None:
        tw = msg.twist if self.stamped else msg
        v, w = tw.linear.x, tw.angular.z
        if not (math.isfinite(v) and math.isfinite(w)) or self.t_ns is None:
            return
        # held from the last step on: the next step integrates the period under it
        self.wheels = ((v - self.b * w) / self.r, (v + self.b * w) / self.r)
        self.last_cmd_ns = self.t_ns
        if self.kind == "command":  # one period under this command, then say where it is
            self.integrate(self.t_ns + self.period_ns)
            self.publish()

    def on_idle(self) -> None:
        now = self.now()
        if self.last_cmd_ns is None or now - self.last_cmd_ns > WATCHDOG_S * 1e9:
            self.step(now)

    def publish(self) -> None:
        self.sent_ns = self.t_ns
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.t_ns, 10**9)
        msg.header.frame_id, msg.child_frame_id = "world", self.child
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, q.z, q.w = self.pose[0], self.pose[1], math.sin(self.pose[2] / 2), \
            math.cos(self.pose[2] / 2)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = self.twist
        self.pub.publish(msg)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ns", required=True, help="the robot's name (its namespace)")
    p.add_argument("--kind", choices=KINDS, default="timer")
    p.add_argument("--slip", type=float, nargs=2, default=(1.0, 1.0), metavar=("LEFT", "RIGHT"))
    p.add_argument("--x", type=float, default=0.0)
    p.add_argument("--y", type=float, default=0.0)
    p.add_argument("--theta-deg", type=float, default=0.0)
    p.add_argument("--rate", type=float, default=50.0, help="odometry rate [Hz]")
    p.add_argument("--wheel-radius", type=float, default=0.05)
    p.add_argument("--half-track", type=float, default=0.10)
    p.add_argument("--odom", default="odom")
    p.add_argument("--cmd-vel", default="cmd_vel")
    p.add_argument("--cmd-type", choices=("twist", "twist_stamped"), default="twist")
    a = p.parse_args(argv)
    if not all(s > 0 and math.isfinite(s) for s in (*a.slip, a.rate, a.wheel_radius, a.half_track)):
        p.error("--slip, --rate, --wheel-radius and --half-track must be finite and > 0")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", a.ns):
        p.error(f"--ns {a.ns!r}: a robot name is letters, digits and '_', not starting with a digit")
    rclpy.init()
    try:
        node = UnicycleDriver(a)
    except (InvalidNamespaceException, InvalidTopicNameException) as exc:
        rclpy.try_shutdown()
        p.error(str(exc).splitlines()[0])
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
