"""The simulation clock: publishes ``/clock`` in fixed steps of simulated time.

Simulated time advances by ``step_ns`` per tick; ticks are paced at ``speed`` times real time
by a wall timer. A timer callback that finds the clock behind its wall-time target publishes one
extra tick (never more, so that controllers keep answering between ticks); when the machine
cannot keep up even so, simulated time slows down but never skips a step.
"""
from __future__ import annotations

import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from swarm_ros import convert, qos, topics


class SimClock(Node):
    def __init__(self, step_ns: int, speed: float, **kwargs) -> None:
        super().__init__("sim_clock", **kwargs)
        self._step_ns = int(step_ns)
        self._pub = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK_PUBLISHER)
        self.now_ns = 0
        self.ticks = 0
        self._running = False
        self._speed = float(speed)
        self._catch_up = speed <= 1.0  # faster clocks favour answered ticks over wall pacing
        self._wall_start = 0.0
        self._timer = self.create_timer(self._step_ns / convert.NS_PER_S / speed, self._tick)

    def clock_subscribers(self) -> int:
        """How many subscriptions to /clock are matched (every plant and time source)."""
        return self._pub.get_subscription_count()

    def start(self) -> None:
        """Publish t = 0 and start advancing."""
        self._running = True
        self._wall_start = time.monotonic()
        self._pub.publish(Clock(clock=convert.to_stamp(self.now_ns)))

    def stop(self) -> None:
        self._running = False
        self._timer.cancel()

    def _tick(self) -> None:
        if not self._running:
            return
        target = (time.monotonic() - self._wall_start) * self._speed * convert.NS_PER_S
        burst = 2 if self._catch_up and target - self.now_ns > 2 * self._step_ns else 1
        for _ in range(burst):
            self.now_ns += self._step_ns
            self.ticks += 1
            self._pub.publish(Clock(clock=convert.to_stamp(self.now_ns)))
