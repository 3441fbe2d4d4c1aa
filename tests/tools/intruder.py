"""An intruder on the swarm's domain, as any process there could be: a plain rclpy node that
publishes on one topic for a while (issue 26 item 2 tests). Written independently of the stack.

    python tests/tools/intruder.py TOPIC KIND SECONDS [RATE_HZ]

KIND: cmd_vel (geometry_msgs/Twist, v = 1.4 m/s), odom (nav_msgs/Odometry at x = 100), clock
(rosgraph_msgs/Clock ticks going back: t = 0, 0.02, ... from the start) or estimate
(swarm_interfaces/LeaderEstimate: x = 100, y = -100, v = 50, omega = 40, issue 26's injection,
stamped with the newest /clock tick heard). It
prints READY once its publisher exists, then DONE when it stops and exits.
"""
import sys
import time

import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock


def main() -> None:
    topic, kind, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    rate = float(sys.argv[4]) if len(sys.argv) > 4 else 50.0
    rclpy.init()
    node = rclpy.create_node("intruder")
    if kind == "cmd_vel":
        pub, msg = node.create_publisher(Twist, topic, 10), Twist()
        msg.linear.x = 1.4
    elif kind == "clock":
        pub, msg = node.create_publisher(Clock, topic, 10), Clock()
    elif kind == "estimate":
        from swarm_interfaces.msg import LeaderEstimate

        pub, msg = node.create_publisher(LeaderEstimate, topic, 10), LeaderEstimate(valid=True)
        msg.x, msg.y, msg.v, msg.omega = 100.0, -100.0, 50.0, 40.0

        def heard(tick: Clock) -> None:
            msg.header.stamp = tick.clock

        node.create_subscription(Clock, "/clock", heard, 10)
    else:
        pub, msg = node.create_publisher(Odometry, topic, 10), Odometry()
        msg.pose.pose.position.x = 100.0
        msg.pose.pose.orientation.w = 1.0
    print("READY", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if kind == "clock":
            msg.clock.nanosec = (msg.clock.nanosec + 20_000_000) % 1_000_000_000
        pub.publish(msg)
        for _ in range(8):  # the /clock ticks heard meanwhile (estimate), without blocking
            rclpy.spin_once(node, timeout_sec=0.0)
        time.sleep(1.0 / rate)
    print("DONE", flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
