"""Publish numbered geometry_msgs/Vector3Stamped messages (vector.x = sequence number).

python seq_publisher.py TOPIC COUNT RATE_HZ: waits (bounded) for a subscriber, publishes COUNT
messages at RATE_HZ, prints "SENT <seq> <wall time>" every 50 messages, waits until every message
is acknowledged by the (reliable) subscribers, prints "DONE <count>". Used by the recorder tests.
"""
from __future__ import annotations

import sys
import time

from swarm_ros import dds


def main() -> int:
    topic, count, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    dds.configure()
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("seq_publisher")
    pub = node.create_publisher(Vector3Stamped, topic,
                                QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            print("NO SUBSCRIBER", flush=True)
            return 1
        time.sleep(0.01)
    time.sleep(0.3)  # let every subscriber's reader match (discovery is per endpoint)
    start = time.monotonic()
    msg = Vector3Stamped()
    for seq in range(count):
        target = start + seq / rate
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        msg.vector.x = float(seq)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        pub.publish(msg)
        if seq % 50 == 0 or seq == count - 1:
            print(f"SENT {seq} {time.time():.6f}", flush=True)
    acked = pub.wait_for_all_acked(Duration(seconds=10))
    print(f"DONE {count} {'acked' if acked else 'not-acked'}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
