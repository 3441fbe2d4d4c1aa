"""Pure laws of the slip-adaptive swarm: numpy only, no rclpy, no file or network I/O.

Floors above this one (``swarm_ros`` glue, the nodes, bringup) import from here; nothing here
imports from them. See ``../../shared/SPEC.md`` for the equations; section numbers below refer to it.
"""
