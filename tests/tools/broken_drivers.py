"""A robot driver as a user would write it from docs/drivers.md, with one fault chosen by ``--fault``.

Plain rclpy and standard messages, nothing of this project: a unicycle whose wheels slip (the
robot covers 1/mu of what the wheels turn), commands on ``cmd_vel`` (Twist), a 0.5 s command
watchdog, and ``nav_msgs/Odometry`` published from a timer on the swarm's ``/clock``
(``use_sim_time``), with TF as REP 105 lays it out. ``--fault none`` keeps the contract; each other
fault breaks one part of it, as drivers seen in the field do:

    wrong_type     odometry as geometry_msgs/PoseStamped (a motion-capture driver's type)
    stamped_cmd    commands taken as TwistStamped while the swarm sends Twist
    best_effort    odometry published best effort (a sensor driver's default)
    wrong_frame    odometry in the robot's own odom frame instead of world
    other_clock    use_sim_time false: stamps on the system clock, not the swarm's /clock
    no_watchdog    the last command is held for ever when commands stop
    twist_only     only the twist is filled in; the pose stays where the robot started
    encoder_odom   the pose is dead-reckoned from the commanded wheel turns: slip is invisible
    slow           odometry at 40 % of the rate (20 Hz of 50)

    python tests/tools/broken_drivers.py ROBOT --fault wrong_frame [--slip 1.3 1.2] [--no-tf]
"""
from __future__ import annotations

import argparse
import math
import sys

import rclpy
from geometry_msgs.msg import PoseStamped, TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

FAULTS = ("none", "wrong_type", "stamped_cmd", "best_effort", "wrong_frame", "other_clock",
          "no_watchdog", "twist_only", "encoder_odom", "slow")
HALF_TRACK_M = 0.1
WATCHDOG_S = 0.5


class Driver(Node):
    def __init__(self, robot: str, fault: str, slip: tuple[float, float], rate_hz: float,
                 tf: bool) -> None:
        super().__init__("driver", namespace=robot, parameter_overrides=[
            Parameter("use_sim_time", value=fault != "other_clock")])
        self.robot, self.fault, self.slip, self.tf = robot, fault, slip, tf
        self.pose = [0.0, 0.0, 0.0]  # the true pose in world
        self.encoder = [0.0, 0.0, 0.0]  # what the wheel turns say, slip unseen
        self.command = (0.0, 0.0)
        self.last_command_s: float | None = None
        self.last_s: float | None = None
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        odom_qos = (QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
                    if fault == "best_effort" else reliable)
        self.odom_pub = self.create_publisher(PoseStamped if fault == "wrong_type" else Odometry,
                                              "odom", odom_qos)
        self.tf_pub = self.create_publisher(TFMessage, "/tf", reliable)
        self.create_subscription(TwistStamped if fault == "stamped_cmd" else Twist, "cmd_vel",
                                 self.on_command, reliable)
        self.create_timer(1.0 / (0.4 * rate_hz if fault == "slow" else rate_hz), self.on_timer)

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_command(self, msg: Twist | TwistStamped) -> None:
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        if math.isfinite(twist.linear.x) and math.isfinite(twist.angular.z):
            self.command = (twist.linear.x, twist.angular.z)
            self.last_command_s = self.now_s()

    def on_timer(self) -> None:
        now = self.now_s()
        if self.last_s is None:
            self.last_s = now
        dt, self.last_s = now - self.last_s, now
        if (self.fault != "no_watchdog" and self.last_command_s is not None
                and now - self.last_command_s > WATCHDOG_S):
            self.command = (0.0, 0.0)
        v, w = self.command
        left, right = v - HALF_TRACK_M * w, v + HALF_TRACK_M * w  # wheel rim speeds
        true_v = (left / self.slip[0] + right / self.slip[1]) / 2.0
        true_w = (right / self.slip[1] - left / self.slip[0]) / (2.0 * HALF_TRACK_M)
        for pose, (pv, pw) in ((self.pose, (true_v, true_w)), (self.encoder, (v, w))):
            heading = pose[2] + pw * dt / 2.0  # midpoint rule
            pose[0] += pv * dt * math.cos(heading)
            pose[1] += pv * dt * math.sin(heading)
            pose[2] += pw * dt
        # encoder odometry reports the wheels' twist too: the command itself
        self.publish(*((v, w) if self.fault == "encoder_odom" else (true_v, true_w)))

    def publish(self, v: float, w: float) -> None:
        stamp = self.get_clock().now().to_msg()
        frame = f"{self.robot}/odom" if self.fault == "wrong_frame" else "world"
        x, y, th = {"twist_only": (0.0, 0.0, 0.0), "encoder_odom": tuple(self.encoder)}.get(
            self.fault, tuple(self.pose))
        if self.fault == "wrong_type":
            msg = PoseStamped()
            msg.header.stamp, msg.header.frame_id = stamp, frame
            self.set_pose(msg.pose, x, y, th)
            self.odom_pub.publish(msg)
        else:
            odom = Odometry()
            odom.header.stamp, odom.header.frame_id = stamp, frame
            odom.child_frame_id = f"{self.robot}/base_link"
            self.set_pose(odom.pose.pose, x, y, th)
            odom.twist.twist.linear.x, odom.twist.twist.angular.z = v, w
            self.odom_pub.publish(odom)
        if self.tf:
            self.tf_pub.publish(TFMessage(transforms=[
                self.transform(stamp, "world", f"{self.robot}/odom", 0.0, 0.0, 0.0),
                self.transform(stamp, f"{self.robot}/odom", f"{self.robot}/base_link", *self.pose),
            ]))

    @staticmethod
    def set_pose(pose, x: float, y: float, th: float) -> None:
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = math.sin(th / 2.0), math.cos(th / 2.0)

    @staticmethod
    def transform(stamp, parent: str, child: str, x: float, y: float, th: float) -> TransformStamped:
        t = TransformStamped()
        t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, parent, child
        t.transform.translation.x, t.transform.translation.y = x, y
        t.transform.rotation.z, t.transform.rotation.w = math.sin(th / 2.0), math.cos(th / 2.0)
        return t


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot")
    parser.add_argument("--fault", choices=FAULTS, default="none")
    parser.add_argument("--slip", type=float, nargs=2, default=(1.3, 1.2))
    parser.add_argument("--rate", type=float, default=50.0)
    parser.add_argument("--no-tf", dest="tf", action="store_false")
    args = parser.parse_args()
    rclpy.init()
    node = Driver(args.robot, args.fault, tuple(args.slip), args.rate, args.tf)
    print("DRIVER UP", flush=True)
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
