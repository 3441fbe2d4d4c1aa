"""The recorder: every topic of a run, as serialized CDR, into a rosbag2-layout MCAP bag.

Subscribes with ``raw=True`` (no deserialisation), to the topics the plan expects from the start
and to any other topic that appears later (graph polled every ``discovery_period_s``).
QoS follows the publishers, like rosbag2: reliable unless some publisher is best effort.
"""
from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bringup_scripts.bag import BagWriter, qos_profile_yaml

IGNORED_TOPICS = frozenset({"/parameter_events"})
# Reader history per topic: bursts wait here while the recorder writes. Measured with
# tests/tools/seq_publisher.py into `swarm record`: depth 1000 lost 2.6 % at 10k msgs/s; depth 20000
# loses nothing at 10k msgs/s sustained for 10 s, and costs no memory until it is used (the
# triangle's supervisor peaks at 91 MB RSS either way).
RECORD_DEPTH = 20000


def message_class(msgtype: str) -> type:
    """``nav_msgs/msg/Odometry`` -> the rclpy message class."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def offered_qos_yaml(profile: QoSProfile) -> str:
    """A publisher's QoS as one entry of rosbag2's ``offered_qos_profiles``."""
    return qos_profile_yaml(
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        history=profile.history.name.lower(),
        depth=int(profile.depth),
    )


class Recorder(Node):
    def __init__(
        self,
        writer: BagWriter,
        expected: dict[str, str],
        log_time_ns: Callable[[], int] | None = None,
        on_message: Callable[[str, bytes], None] | None = None,
        discovery_period_s: float = 0.5,
        flush_period_s: float = 0.5,
        only: set[str] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__("swarm_recorder", **kwargs)
        self._writer = writer
        self._now_ns = log_time_ns or time.time_ns
        self._on_message = on_message
        self._only = only
        self._expected = dict(expected)
        self._subs: dict[str, Any] = {}
        self._registered: set[str] = set()
        self.received = 0
        for topic, msgtype in self._expected.items():
            self._subscribe(topic, msgtype, reliable=True)
        self.create_timer(discovery_period_s, self._discover)
        self.create_timer(flush_period_s, self._writer.flush)

    def unmatched(self) -> list[str]:
        """Expected topics with no publisher matched yet."""
        return [t for t in self._expected if self._subs[t].get_publisher_count() == 0]

    def register_expected(self) -> None:
        """Add every matched expected topic to the bag now (before the clock starts), so that the
        work of writing schemas does not land on the first ticks of the run."""
        for topic, msgtype in self._expected.items():
            if topic not in self._registered and self._subs[topic].get_publisher_count() > 0:
                self._register(topic, msgtype)

    def _register(self, topic: str, msgtype: str) -> None:
        """Add the topic to the bag at its first message, when its publishers are known."""
        info = self.get_publishers_info_by_topic(topic)
        type_hash = _rihs01(info[0].topic_type_hash) if info else ""
        qos_text = "".join(offered_qos_yaml(i.qos_profile) for i in info)
        self._writer.add_topic(topic, msgtype, qos_profiles_yaml=qos_text, type_hash=type_hash)
        self._registered.add(topic)

    def _subscribe(self, topic: str, msgtype: str, reliable: bool) -> None:
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=RECORD_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
        )

        def on_message(data: bytes, topic: str = topic) -> None:
            if topic not in self._registered:
                self._register(topic, msgtype)
            self._writer.write(topic, self._now_ns(), data)
            self.received += 1
            if self._on_message is not None:
                self._on_message(topic, data)

        self._subs[topic] = self.create_subscription(
            message_class(msgtype), topic, on_message, profile, raw=True
        )

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in IGNORED_TOPICS or len(types) != 1:
                continue
            if self._only is not None and topic not in self._only:
                continue
            info = self.get_publishers_info_by_topic(topic)
            if not info:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in info)
            try:
                self._subscribe(topic, types[0], reliable)
            except (ImportError, AttributeError):
                self.get_logger().warning(f"cannot record {topic}: unknown type {types[0]}")
                self._subs[topic] = None


def _rihs01(type_hash: object) -> str:
    """rclpy's TypeHash as the ``RIHS01_<hex>`` string rosbag2 records ('' if unset)."""
    value = bytes(getattr(type_hash, "value", b"") or b"")
    if getattr(type_hash, "version", 0) != 1 or not any(value):
        return ""
    return "RIHS01_" + value.hex()


def drain(executor: Any, recorder: Recorder, quiet_s: float = 0.3, max_s: float = 3.0) -> None:
    """Spin until ``recorder`` has heard nothing new for ``quiet_s`` (at most ``max_s``): what
    was delivered before a stop is still in the readers' queues and gets written."""
    end = time.monotonic() + max_s
    last, quiet_since = recorder.received, time.monotonic()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if recorder.received != last:
            last, quiet_since = recorder.received, time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            return
