"""The bags room: rosbag2 (MCAP) bags written, read, recovered and described, without rclpy; the
recorder that writes what a graph publishes into one, ``swarm record``, ``swarm replay`` and
``swarm info``. It imports floors 1-3 only, no other room."""
