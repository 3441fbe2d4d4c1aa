"""A stand-in for a real robot's driver, written against docs/drivers.md only.

It shares no code with ``sim_robot`` (nor imports anything of this project): its own plant
integration (RK4 on the wheel speeds, 5 ms steps), its own frames (``<robot>/base_footprint``),
TwistStamped commands as Jazzy's diff_drive_controller takes them, and odometry published on the
swarm's simulated time: it steps on every ``/clock`` message (reliable subscription) and publishes
at its own rate, as a ros2_control driver stepped by a simulator does. Its wheels slip by fixed
ratios given on the command line.

    python tests/tools/standin_driver.py ROBOT --x 0.1 --y 0.3 --theta 0 --slip 1.5 1.5 \\
        --odom /f2/driver/odom --cmd-vel /f2/driver/cmd_vel
"""
from __future__ import annotations

import argparse
import math
import sys

import rclpy
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

WHEEL_RADIUS = 0.05
HALF_TRACK = 0.10
STEP_S = 0.005
COMMAND_TIMEOUT_S = 0.5


class StandInDriver(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("standin_driver", namespace=args.robot,
                         parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.x, self.y, self.theta = args.x, args.y, args.theta
        self.slip = args.slip
        self.wheels = (0.0, 0.0)  # rad/s as commanded
        self.t: float | None = None
        self.clock: float | None = None  # the latest /clock time
        self.next_pub = 0.0
        self.period = 1.0 / args.rate
        self.last_cmd: float | None = None
        self.child = f"{args.robot}/base_footprint"
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Odometry, args.odom, qos)
        self.create_subscription(TwistStamped, args.cmd_vel, self.on_cmd, qos)
        self.create_subscription(Clock, "/clock", self.on_clock, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def on_clock(self, msg: Clock) -> None:
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.clock is not None and t <= self.clock:
            return
        self.clock = t
        if t >= self.next_pub - 1e-9:
            self.publish(t)
            while self.next_pub <= t + 1e-9:
                self.next_pub += self.period

    def body(self) -> tuple[float, float]:
        left = WHEEL_RADIUS * self.wheels[0] / self.slip[0]
        right = WHEEL_RADIUS * self.wheels[1] / self.slip[1]
        return (left + right) / 2.0, (right - left) / (2.0 * HALF_TRACK)

    def integrate(self, until: float) -> None:
        if self.t is None:
            self.t = until
            return
        v, w = self.body()

        def f(th: float) -> tuple[float, float, float]:
            return v * math.cos(th), v * math.sin(th), w

        while self.t < until - 1e-12:
            h = min(STEP_S, until - self.t)
            k1 = f(self.theta)
            k2 = f(self.theta + h / 2 * k1[2])
            k3 = f(self.theta + h / 2 * k2[2])
            k4 = f(self.theta + h * k3[2])
            self.x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            self.y += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            self.theta += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            self.t += h

    def on_cmd(self, msg: TwistStamped) -> None:
        v, w = msg.twist.linear.x, msg.twist.angular.z
        if not (math.isfinite(v) and math.isfinite(w)):
            return
        if self.clock is None:
            return
        now = self.clock
        self.integrate(now)
        self.wheels = ((v - HALF_TRACK * w) / WHEEL_RADIUS, (v + HALF_TRACK * w) / WHEEL_RADIUS)
        self.last_cmd = now

    def publish(self, now: float) -> None:
        if self.last_cmd is not None and now - self.last_cmd > COMMAND_TIMEOUT_S:
            self.integrate(self.last_cmd + COMMAND_TIMEOUT_S)
            self.wheels = (0.0, 0.0)
        self.integrate(now)
        v, w = self.body()
        msg = Odometry()
        nanos = round(now * 1e9)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(nanos, 1_000_000_000)
        msg.header.frame_id = "world"
        msg.child_frame_id = self.child
        msg.pose.pose.position.x, msg.pose.pose.position.y = self.x, self.y
        msg.pose.pose.orientation.z = math.sin(self.theta / 2)
        msg.pose.pose.orientation.w = math.cos(self.theta / 2)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
        self.pub.publish(msg)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("robot")
    parser.add_argument("--x", type=float, default=0.0)
    parser.add_argument("--y", type=float, default=0.0)
    parser.add_argument("--theta", type=float, default=0.0)
    parser.add_argument("--slip", type=float, nargs=2, default=(1.0, 1.0))
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--odom", required=True)
    parser.add_argument("--cmd-vel", required=True)
    args = parser.parse_args()
    rclpy.init()
    node = StandInDriver(args)
    print("DRIVER UP", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
