"""``swarm replay``: publish a recorded bag again, with its recorded timing.

Messages are published as recorded (serialized CDR, no deserialisation) at
``start + (log_time - first_log_time) / rate`` of wall time. The recorded ``/clock`` is just
another topic: replaying it drives live nodes on the bag's simulated time, so live robots can be
run against a recorded one without knowing it is a replay. ``--clock`` instead publishes a fresh
``/clock`` from the playback position (every ``clock_period_s`` of bag time) and drops the recorded
one. Remapping renames topics on the way out (``/leader/odom:=/ghost/odom``).
"""
from __future__ import annotations

import fnmatch
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bringup_scripts.bags.files import BagError
from bringup_scripts.bags.reader import bag_topics, read_raw
from swarm_ros import convert, dds, topics

START_MATCH_TIMEOUT_S = 10.0


class ReplayError(RuntimeError):
    """A replay that cannot start; one line."""


@dataclass
class ReplayOptions:
    rate: float = 1.0
    topics: Sequence[str] = ()  # exact names or glob patterns; empty: all
    exclude: Sequence[str] = ()
    remap: dict[str, str] = field(default_factory=dict)
    loop: bool = False
    clock: bool = False
    clock_period_s: float = 0.02
    domain_id: int | None = None
    wait_for_subscribers: bool = True
    delay_s: float = 0.5  # after every topic has a subscriber, so that all of them match
    min_subscribers: dict[str, int] = field(default_factory=dict)  # topic -> how many to await


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        source, sep, target = item.partition(":=")
        if not sep or not source or not target:
            raise ReplayError(f"--remap {item!r}: expected FROM:=TO")
        out[source] = target
    return out


def parse_wait_for(items: Sequence[str]) -> dict[str, int]:
    out = {}
    for item in items:
        topic, sep, count = item.rpartition("=")
        if not sep or not topic or not count.isdigit():
            raise ReplayError(f"--wait-for {item!r}: expected TOPIC=N")
        out[topic] = int(count)
    return out


def select_topics(available: dict[str, str], options: ReplayOptions) -> dict[str, str]:
    def matches(topic: str, patterns: Sequence[str]) -> bool:
        return any(fnmatch.fnmatchcase(topic, p) for p in patterns)

    chosen = {t: ty for t, ty in available.items()
              if (not options.topics or matches(t, options.topics))
              and not matches(t, options.exclude)}
    if options.clock:
        chosen.pop(topics.CLOCK, None)
    # the bringups' handshake of the recorded run: replayed, it would tell a live bringup that
    # robots of the past are ready (replay --topics /swarm/bringups still can, for a test)
    if topics.BRINGUPS not in options.topics:
        chosen.pop(topics.BRINGUPS, None)
    missing = [p for p in options.topics if not any(fnmatch.fnmatchcase(t, p) for t in available)]
    if missing:
        raise ReplayError(f"no topic in the bag matches {missing[0]!r} "
                          f"(bag has: {', '.join(sorted(available))})")
    if not chosen:
        raise ReplayError("nothing to replay after --topics/--exclude")
    return chosen


def replay(bag_dir: str | Path, options: ReplayOptions,
           stop: threading.Event | None = None,
           on_published: Callable[[str, int], None] | None = None) -> int:
    """Replay the bag; returns the number of messages published."""
    bag_dir = Path(bag_dir)
    if not options.rate > 0:
        raise ReplayError(f"--rate must be > 0, got {options.rate}")
    try:
        available = bag_topics(bag_dir)
    except BagError:
        raise
    chosen = select_topics(available, options)
    stop = stop or threading.Event()

    dds.configure(options.domain_id)
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from bringup_scripts.bags.recorder import message_class

    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("swarm_replay", context=context)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    published = 0
    try:
        pubs = {t: node.create_publisher(message_class(ty), options.remap.get(t, t), qos)
                for t, ty in chosen.items()}
        clock_pub = node.create_publisher(Clock, topics.CLOCK, qos) if options.clock else None
        if options.wait_for_subscribers:
            _wait_for_subscribers({t: (p, options.min_subscribers.get(t, 1))
                                   for t, p in pubs.items()}, stop)
        stop.wait(options.delay_s)
        while not stop.is_set():
            published += _play_once(bag_dir, chosen, pubs, clock_pub, options, stop, on_published)
            if not options.loop:
                break
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return published


def _wait_for_subscribers(pubs: dict, stop: threading.Event) -> None:
    """Wait (bounded) until every replayed topic has its subscribers (``--wait-for TOPIC=N``,
    else one): the first messages of a replay
    are not lost to discovery. Like rosbag2's ``--delay``, ``delay_s`` then lets the other
    subscribers of the same topics match too."""
    deadline = time.monotonic() + START_MATCH_TIMEOUT_S
    while not stop.is_set() and time.monotonic() < deadline:
        if all(p.get_subscription_count() >= n for p, n in pubs.values()):
            return
        time.sleep(0.02)


def _play_once(bag_dir, chosen, pubs, clock_pub, options, stop, on_published) -> int:
    from rosgraph_msgs.msg import Clock

    count = 0
    first: int | None = None
    start = 0.0
    next_clock_ns: int | None = None
    period_ns = int(options.clock_period_s * convert.NS_PER_S)
    for msg in read_raw(bag_dir, chosen):
        if stop.is_set():
            break
        if first is None:  # the schedule starts with the first message, not with opening the bag
            first = msg.log_time_ns
            next_clock_ns = first
            start = time.monotonic()
        if clock_pub is not None and next_clock_ns is not None:
            while next_clock_ns <= msg.log_time_ns:  # fresh /clock up to this message's time
                _sleep_until(start + (next_clock_ns - first) / convert.NS_PER_S / options.rate, stop)
                clock_pub.publish(Clock(clock=convert.to_stamp(next_clock_ns)))
                next_clock_ns += period_ns
        _sleep_until(start + (msg.log_time_ns - first) / convert.NS_PER_S / options.rate, stop)
        pubs[msg.topic].publish(msg.data)
        count += 1
        if on_published is not None:
            on_published(msg.topic, msg.log_time_ns)
    return count


def _sleep_until(deadline: float, stop: threading.Event) -> None:
    delay = deadline - time.monotonic()
    if delay > 0:
        stop.wait(delay)
