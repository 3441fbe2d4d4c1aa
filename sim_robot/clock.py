"""The simulation clock: publishes ``/clock`` in fixed steps of simulated time.

Two pacings:

- **real time** (default): a wall timer publishes one step every ``step / speed`` seconds. A late
  tick is never made up by a burst (controllers answer each tick before the next): when the
  machine cannot keep up, simulated time slows down, it never skips.
- **lockstep**: no timer; the owner calls :meth:`advance` once every robot has answered the current
  tick, so no run ever falls behind or depends on machine load. ``speed`` then only caps the pace
  (``inf``: as fast as the graph answers).
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from swarm_ros import cdr, convert, topics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS


class SimClock(Node):
    def __init__(self, step_ns: int, speed: float, lockstep: bool = False,
                 qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__("sim_clock", **kwargs)
        self._step_ns = int(step_ns)
        self._speed = float(speed)
        self._pub = self.create_publisher(Clock, topics.CLOCK, qos.clock)
        self.now_ns = 0
        self.ticks = 0
        self.lockstep = lockstep
        self._running = False
        self._wall_start = 0.0
        self._timer = None
        if not lockstep:
            self._timer = self.create_timer(self._step_ns / convert.NS_PER_S / speed, self._tick)

    def clock_subscribers(self) -> int:
        """How many subscriptions to /clock are matched (every plant and time source)."""
        return self._pub.get_subscription_count()

    @property
    def step_ns(self) -> int:
        return self._step_ns

    def start(self) -> None:
        """Publish t = 0 and start advancing."""
        self._running = True
        self._wall_start = time.monotonic()
        if self._timer is not None:
            self._timer.reset()  # the first step is one whole period after t = 0
        self._publish_now()

    def stop(self) -> None:
        self._running = False
        if self._timer is not None:
            self._timer.cancel()

    def may_advance(self) -> bool:
        """Lockstep: whether the speed cap allows the next step now."""
        if not math.isfinite(self._speed):
            return True
        due = (self.now_ns + self._step_ns) / convert.NS_PER_S / self._speed
        return time.monotonic() - self._wall_start >= due

    def advance(self) -> None:
        """Publish the next step (lockstep pacing)."""
        if self._running:
            self._publish_next()

    def repeat(self) -> None:
        """Lockstep: publish the current step again, for a process that lost it (one whose
        subscription matched the clock just after it went out). A repeated tick changes nothing
        for a node that had it: plants, reference robots and observers ignore a tick that is not
        newer than their last."""
        if self._running:
            self._publish_now()

    def _publish_now(self) -> None:
        # raw CDR (swarm_ros/cdr.py), the same bytes as the message: none built per tick
        self._pub.publish(cdr.encode_clock(self.now_ns))

    def _tick(self) -> None:
        if self._running:
            self._publish_next()

    def _publish_next(self) -> None:
        self.now_ns += self._step_ns
        self.ticks += 1
        self._publish_now()
