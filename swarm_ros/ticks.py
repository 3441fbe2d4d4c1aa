"""``/clock`` ticks for the nodes of one process: one subscription instead of two per node.

A node on simulated time normally hears ``/clock`` twice: its time source subscribes to keep
``get_clock()`` current, and the plants, reference robots and observers subscribe again to act on
every tick. In a process hosting a whole swarm that is about 20 deliveries of the same message per
tick, each taken, decoded and dispatched by the executor on its own: the largest single share of
a lockstep tick. A :class:`ClockHub` takes each tick once, sets the ROS time of every attached
node's clock, then calls the nodes' tick handlers in the order they were added (a fixed order:
lockstep runs stay reproducible).

A hub can also be given something to run after each handler (:meth:`ClockHub.between`): the host
hands it the delivery of its in-process links (:mod:`swarm_ros.local_links`), so that what a
robot's plant and observer publish on a tick reaches that robot's controller, and its command the
plant, before the next robot's plant moves. Handlers are added robot by robot, so each robot
answers its odometry within its own turn, not after every robot of the process has moved.

Nodes take a hub as an optional ``clock_hub`` argument and call :func:`subscribe` for their tick
handler: alone (``ros2 run``, a node per process) they subscribe themselves, as before. A node
attached to a hub must be created with ``use_sim_time`` False, or its own time source would
subscribe too; the hub makes its clock follow ``/clock`` instead (``bringup_scripts.host`` does
both).

On system time (``swarm run --system-time``, a fleet without ``/clock``) a hub made with
``wall_period_ns`` subscribes nothing: a timer on the wall clock makes the ticks, stamped with
the system time rounded down to the period (every process of the swarm on one grid), and the
nodes' clocks are left on system time.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import ROSClock
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock

from swarm_ros import qos, topics
from swarm_ros.runtime import Throttle

TickHandler = Callable[[Clock], None]
RESTART_S = 1.0  # a clock going back that then runs on this long is a restart (a replay's loop)


class ClockGuard:
    """Which ``/clock`` ticks a process takes (issue 26 item 4). A tick older than the last one
    taken is refused and said, counted in :attr:`refused`: taken, it would set every node's time
    back, and each later valid message would look stamped "ahead of the clock" and be dropped
    (an intruder's ticks at t = 0 did that to f3). A clock that goes back and then runs on by
    itself for :data:`RESTART_S` (a replay starting over, a simulator reset) is taken again from
    there, and said: a lone publisher's restart, not a glitch. Pure: :meth:`take` is given each
    tick's stamp."""

    def __init__(self) -> None:
        self.last_ns = -1  # the last tick taken
        self.refused = 0
        self.taken = True  # whether the last tick given to take() was taken
        self._since_ns: int | None = None  # where a run of refused ticks, each later, began
        self._run_ns = -1  # the last tick of that run

    def take(self, stamp_ns: int) -> str | None:
        """Take the tick stamped ``stamp_ns`` or refuse it (:attr:`taken`); what to say, if
        anything."""
        if stamp_ns >= self.last_ns:
            self.last_ns, self.taken, self._since_ns = stamp_ns, True, None
            return None
        if self._since_ns is not None and stamp_ns > self._run_ns:
            self._run_ns = stamp_ns
            if stamp_ns - self._since_ns >= RESTART_S * 1e9:
                back_from = self.last_ns
                self.last_ns, self.taken, self._since_ns = stamp_ns, True, None
                return (f"/clock went back from {back_from / 1e9:.3f} s and ran on for "
                        f"{RESTART_S:g} s: taken as a restart of the clock, at {stamp_ns / 1e9:.3f} s")
        else:
            self._since_ns = self._run_ns = stamp_ns
        self.refused += 1
        self.taken = False
        return (f"refusing a /clock tick that goes back, from {self.last_ns / 1e9:.3f} s to "
                f"{stamp_ns / 1e9:.3f} s")



def on_system_time(node: Node) -> bool:
    """Whether ``node``'s clock is system time, not ``/clock`` (``swarm run --system-time``):
    no tick pairs its inputs then."""
    return not getattr(node.get_clock(), "ros_time_is_active", False)


class ClockHub:
    """The one ``/clock`` subscription of a process, owned by ``node`` (a node of its own)."""

    def __init__(self, node: Node, wall_period_ns: int | None = None) -> None:
        self._time_source = TimeSource()  # no node of its own: it never subscribes itself
        self._time_source.ros_time_is_active = wall_period_ns is None
        self._handlers: list[TickHandler] = []
        self._between: Callable[[], object] = _nothing
        self._before: Callable[[], object] = _nothing
        self.subscription: Any = None
        self._period_ns = wall_period_ns
        self._last_tick_ns = -1
        self.guard = ClockGuard()
        self._warn = Throttle(node.get_logger().warning)
        if wall_period_ns is None:
            self.subscription = node.create_subscription(Clock, topics.CLOCK, self._on_clock,
                                                         qos.CLOCK_TICKS)
        else:  # the node's clock is system time (use_sim_time false): its timer is a wall one
            self.timer = node.create_timer(wall_period_ns / 1e9, self._on_wall_timer)

    @property
    def system_time(self) -> bool:
        return self._period_ns is not None

    def attach(self, node: Node) -> None:
        """Make ``node``'s clock follow ``/clock`` (the node was created with use_sim_time False);
        on system time, leave it on system time."""
        if self._period_ns is not None:
            return
        clock = node.get_clock()
        assert isinstance(clock, ROSClock)  # a node's clock is ROS time unless told otherwise
        self._time_source.attach_clock(clock)

    def add(self, handler: TickHandler) -> None:
        self._handlers.append(handler)

    def between(self, settle: Callable[[], object]) -> None:
        """Run ``settle`` after every handler of a tick (once per handler, in their order)."""
        self._between = settle

    def before(self, prepare: Callable[[], object]) -> None:
        """Run ``prepare`` once at every tick, before its first handler (the host's reader gate
        reads its writers' reader counts there, swarm_ros/reader_gate.py)."""
        self._before = prepare

    def _on_wall_timer(self) -> None:
        assert self._period_ns is not None
        tick_ns = time.time_ns() // self._period_ns * self._period_ns
        if tick_ns <= self._last_tick_ns:
            return
        self._last_tick_ns = tick_ns
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(tick_ns, 1_000_000_000)
        self._dispatch(msg)

    def _on_clock(self, msg: Clock) -> None:
        stamp_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        said = self.guard.take(stamp_ns)
        if said is not None:
            self._warn(said)
        if not self.guard.taken:
            return  # a tick that goes back: neither the time nor a handler sees it
        # time first: a handler that publishes (or a callback it triggers) reads the new time
        self._time_source.clock_callback(msg)
        self._dispatch(msg)

    def _dispatch(self, msg: Clock) -> None:
        self._before()
        settle = self._between
        for handler in self._handlers:
            handler(msg)
            settle()


def _nothing() -> None:
    return None


def subscribe(node: Node, handler: TickHandler, hub: ClockHub | None,
              profile: QoSProfile = qos.CLOCK_TICKS) -> Any:
    """Have ``handler`` called on every ``/clock`` tick: through ``hub`` when the process has
    one, else by a subscription of ``node``'s own (returned) with QoS ``profile``."""
    if hub is not None:
        hub.add(handler)
        return None
    return node.create_subscription(Clock, topics.CLOCK, handler, profile)
