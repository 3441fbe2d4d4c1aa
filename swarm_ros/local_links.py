"""In-process delivery between a robot's own nodes: rclcpp's intra-process communication, for
rclpy, which has none.

A host process runs each of its robots' nodes together (plant, controller, observer, the
leader's reference). Through DDS each message from one of them to another costs the writer a
delivery to an intra-process reader and the receiver a take through the executor: on this VM
(Fast DDS 2.14, EventsExecutor, raw CDR) a publish took 18 us with one local reader against 9 us
with a reader in another process only, and the local reader's take and callback 12 us more
(``BENCHMARKS.md``). On the lockstep triangle 12 of the host's messages a tick go from a
robot's node to another of the same robot: commands to the plant, odometry to the controller,
the observer's estimate to its controller, the reference to the leader's controller.

:class:`LocalLinks` takes, once every node of the process exists, each subscription whose topic
only publishers of the same robot (node namespace) in this process write, with the same message
type, out of DDS: the DDS subscription is destroyed and the callback is fed by those publishers
directly. Links between robots stay on DDS, even within one process: the observers exchange
their estimates over the neighbour topics only, as the graph shows (``ros2 node info``).

Every publication still goes to DDS as well, while a DDS reader reads it (other processes, a
user's tools: :mod:`swarm_ros.reader_gate`), and to the recorder's tap.
Messages wait in a queue per subscription, as deep as its QoS history (KEEP_LAST: the oldest is
dropped, as DDS would), and :meth:`LocalLinks.deliver` runs their callbacks in publication
order; the process's spin loop calls it after every ``spin_once``, so a callback never runs
inside another node's publish.

What changes for a user: a subscription fed locally is not a DDS reader, so tools that list the
graph (``ros2 topic info /f1/odom``) do not show it, and a publisher of its topic in another
process (a second source of one robot's odometry, say) is not heard by it. A real driver of a
robot is such a process: its plant is then not started, so the robot's controller subscribes to
its odometry over DDS as before. ``swarm run --no-intra-process`` keeps every link on DDS.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from rclpy.qos import HistoryPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.subscription import Subscription


@dataclass
class _Reader:
    """A subscription fed in-process: its callback, whether it takes raw CDR, its queue."""

    topic: str
    callback: Callable[[Any], None]
    raw: bool
    msg_type: Any
    queue: deque = field(default_factory=deque)


class LocalLinks:
    """The in-process links of one process's nodes (module docstring)."""

    def __init__(self) -> None:
        self._readers: dict[str, list[_Reader]] = {}
        self._ready: deque[_Reader] = deque()  # a reader appears once per message queued
        self.delivered = 0
        self.dropped = 0

    @property
    def topics(self) -> list[str]:
        """The topics that have in-process readers."""
        return sorted(self._readers)

    def connect(self, nodes: Iterable[Any]) -> int:
        """Feed in-process every subscription of ``nodes`` that a publisher of ``nodes`` writes;
        return how many were taken out of DDS. Call once, after every node exists."""
        nodes = list(nodes)
        writers: dict[str, list[tuple[str, Any]]] = {}  # topic -> (namespace, publisher)
        for node in nodes:
            for pub in node.publishers:
                writers.setdefault(pub.topic_name, []).append((node.get_namespace(), pub))
        moved = 0
        for node in nodes:
            for sub in list(node.subscriptions):
                topic = sub.topic_name
                pubs = writers.get(topic, [])
                if not pubs or any(ns != node.get_namespace() or p.msg_type is not sub.msg_type
                                   for ns, p in pubs):
                    continue  # no writer here, another robot's, or another type: DDS
                if sub._callback_type is not Subscription.CallbackType.MessageOnly:
                    continue  # a callback that wants a MessageInfo stays on DDS
                depth = (sub.qos_profile.depth
                         if sub.qos_profile.history is not HistoryPolicy.KEEP_ALL else 0)
                reader = _Reader(topic, sub.callback, bool(sub.raw), sub.msg_type,
                                 deque(maxlen=depth or None))
                node.destroy_subscription(sub)
                self._readers.setdefault(topic, []).append(reader)
                moved += 1
        for topic, pubs in writers.items():
            if topic in self._readers:
                for _, pub in pubs:
                    pub.publish = self._publisher(pub.publish, self._readers[topic])
        return moved

    def _publisher(self, dds_publish: Callable[[Any], None],
                   readers: list[_Reader]) -> Callable[[Any], None]:
        ready = self._ready

        def publish(msg: Any) -> None:
            dds_publish(msg)  # the recorder and every other process still hear it
            raw = msg if isinstance(msg, bytes) else None
            for reader in readers:
                if reader.raw:
                    if raw is None:
                        raw = serialize_message(msg)
                    payload: Any = raw
                else:
                    payload = deserialize_message(msg, reader.msg_type) if raw is not None else msg
                if reader.queue.maxlen is not None and len(reader.queue) == reader.queue.maxlen:
                    self.dropped += 1  # the oldest goes, as from a KEEP_LAST history
                else:
                    ready.append(reader)
                reader.queue.append(payload)

        return publish

    def deliver(self) -> int:
        """Run the callbacks of every queued message, also those their callbacks publish, in
        publication order; return how many ran."""
        ready = self._ready
        count = 0
        while ready:
            reader = ready.popleft()
            reader.callback(reader.queue.popleft())
            count += 1
        self.delivered += count
        return count
