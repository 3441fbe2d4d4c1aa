"""The simulation clock: publishes ``/clock`` in fixed steps of simulated time.

Simulated time advances by ``step_ns`` per tick; ticks are paced at ``speed`` times real time
by a wall timer. A late tick is never made up by a burst of ticks (controllers answer each tick
before the next one): when the machine cannot keep up, simulated time slows down, never skips.
"""
from __future__ import annotations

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
        self._timer = self.create_timer(self._step_ns / convert.NS_PER_S / speed, self._tick)

    def clock_subscribers(self) -> int:
        """How many subscriptions to /clock are matched (every plant and time source)."""
        return self._pub.get_subscription_count()

    def start(self) -> None:
        """Publish t = 0 and start advancing."""
        self._running = True
        self._timer.reset()  # the first step is one whole period after t = 0, not a timer phase
        self._pub.publish(Clock(clock=convert.to_stamp(self.now_ns)))

    def stop(self) -> None:
        self._running = False
        self._timer.cancel()

    def _tick(self) -> None:
        if not self._running:
            return
        self.now_ns += self._step_ns
        self.ticks += 1
        self._pub.publish(Clock(clock=convert.to_stamp(self.now_ns)))
