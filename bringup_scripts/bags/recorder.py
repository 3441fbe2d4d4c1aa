"""The recorder: every topic of a run, as serialized CDR, into a rosbag2-layout MCAP bag.

Subscribes with ``raw=True`` (no deserialisation), to the topics the plan expects from the start
and to any other topic that appears later (graph polled every ``discovery_period_s``).
QoS follows the publishers, like rosbag2: reliable unless some publisher is best effort.

Messages are taken in batches: when a reader has one message ready, every message already
waiting in it is taken at once (``take_message`` in a loop, up to ``MAX_BATCH``) and written with
one :meth:`BagWriter.write_columns`. Without an ``on_message`` hook, a batch costs no Python work
a message but the take itself (one log time for the batch, or DDS arrival times in the reader
thread); with one, each message gets its own log time, then the hook. Two ways to run:

- in the caller's executor (default): the subscription callback takes the batch, so the hook
  ``on_message`` runs in the executor's thread, message by message and in order, as the
  supervisor of ``swarm run`` needs (its lockstep clock advances from the hook);
- ``reader_thread=True``: a thread of the recorder waits on its readers with a wait set and takes
  from them, so the executor only runs the discovery and flush timers; ``on_message`` then runs in
  that thread. About 25 % less CPU a message and not slowed by other callbacks of the executor
  (measured with ``swarm bench recorder``); for a recorder in its own process (``swarm record``).

Zero drops at high rates also needs DDS room for bursts: see ``swarm bench recorder``.

``swarm run`` hears its own host processes through pipes instead (:mod:`swarm_ros.tap`):
:meth:`Recorder.take_over` drops the DDS subscriptions of the topics the hosts tap, before the
clock starts, and :meth:`Recorder.record_tapped` records what the taps deliver, with the same
hook and log time as a message taken from DDS.

Two topics are always subscribed, whatever the plan: ``/rosout`` (every node's log; transient
local, as its publishers are, so what a node said before the recorder matched it is recorded
too) and ``/diagnostics``. A recorder given the topics of a swarm (``expected`` naming robots)
also says how its robots are (:mod:`swarm_ros.diagnostics`): once a second of simulated time it
publishes a ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` and records it (its own copy
heard back over DDS is not recorded twice; other publishers' diagnostics are recorded as they
come). docs/diagnostics.md.
"""
from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Callable
from operator import itemgetter
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bringup_scripts.bags.files import BagError
from bringup_scripts.bags.writer import FLUSH_PERIOD_S, BagWriter, qos_profile_yaml
from swarm_ros import topics
from swarm_ros.diagnostics import Status, SwarmHealth, encode

IGNORED_TOPICS = frozenset({"/parameter_events"})
ROSOUT, ROSOUT_TYPE = "/rosout", "rcl_interfaces/msg/Log"
# subscribed from the start, expected or not (what nodes log; what anyone diagnoses): topic ->
# (type, durability)
ALWAYS = {ROSOUT: (ROSOUT_TYPE, DurabilityPolicy.TRANSIENT_LOCAL),
          topics.DIAGNOSTICS: (topics.DIAGNOSTICS_TYPE, DurabilityPolicy.VOLATILE)}
OWN_ECHOES = 64  # our own diagnostics awaited back over DDS, at most (not recorded twice)
# Reader history per topic: bursts wait here while the recorder writes. Measured with
# tests/tools/seq_publisher.py into `swarm record`: depth 1000 lost 2.6 % at 10k msgs/s; depth 20000
# loses nothing at 10k msgs/s sustained for 10 s, and costs no memory until it is used (the
# triangle's supervisor peaks at 91 MB RSS either way).
RECORD_DEPTH = 20000
# Most messages taken from one reader in one go: bounds how long one busy topic holds the
# executor (about 5 ms) before the other callbacks run.
MAX_BATCH = 1000
# Reader thread: after a round that took messages, sleep NAP_S so that the next round finds
# batches rather than single messages (a wake-up costs more than taking a message). The wait
# shows in no log time: with the wall clock these are the DDS arrival times.
NAP_S = 0.004
WAIT_TIMEOUT_NS = 50_000_000  # reader thread: how often it looks for new readers or a stop
# (data, info) as take_message returns it: the data, the info, and the info's DDS arrival time
_DATA, _INFO, _RECEIVED = itemgetter(0), itemgetter(1), itemgetter("received_timestamp")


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
    """Record every (expected or discovered) topic into ``writer``; see the module doc.

    Parameters
    ----------
    writer : BagWriter
        The bag; the caller closes it after :meth:`destroy_node` (or after :func:`drain`).
    expected : dict
        topic -> type subscribed from the start (reliable).
    log_time_ns : callable, optional
        The log time of a message, read as it is taken (default: the wall clock): with
        ``on_message``, once a message, before the hook sees it; without, once a batch, after it is
        taken (its messages, taken back to back in microseconds, share it). With the reader
        thread, the wall clock (None or ``time.time_ns``) is the time each message arrived in DDS
        (its ``received_timestamp``), which the thread's naps do not shift.
    on_message : callable, optional
        ``(topic, cdr_bytes)`` for every message, after its log time is read.
    reader_thread : bool
        Take messages in a thread of the recorder instead of the executor's callbacks.
    history_depth : int
        Reader history per topic (``swarm bench recorder`` undersizes it to show drops).
    diagnostics : bool, optional
        Publish and record the robots' health on /diagnostics (default: when ``expected`` names
        robots, see :mod:`swarm_ros.diagnostics`).
    """

    def __init__(
        self,
        writer: BagWriter,
        expected: dict[str, str],
        log_time_ns: Callable[[], int] | None = None,
        on_message: Callable[[str, bytes], None] | None = None,
        discovery_period_s: float = 0.5,
        flush_period_s: float = FLUSH_PERIOD_S,
        only: set[str] | None = None,
        reader_thread: bool = False,
        history_depth: int = RECORD_DEPTH,
        diagnostics: bool | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__("swarm_recorder", **kwargs)
        self._writer = writer
        self._now_ns = log_time_ns or time.time_ns
        # in the reader thread, the wall clock is read by DDS as messages arrive
        self._arrival_times = reader_thread and log_time_ns in (None, time.time_ns)
        self._on_message = on_message
        self._only = only
        self._expected = dict(expected)
        self._depth = int(history_depth)
        self._subs: dict[str, Any] = {}
        self._tapped: dict[str, str] = {}  # topic -> type, delivered by host taps (take_over)
        self._registered: set[str] = set()
        self.received = 0
        self.tapped_received = 0  # of which through record_tapped
        # reader thread: the readers live on a node no executor knows, so only the thread takes
        self._reader_node: Node | None = None
        self._readers: tuple[tuple[str, str, Any], ...] = ()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.reader_error: BaseException | None = None
        if reader_thread:
            self._reader_node = Node("swarm_recorder_reader", **kwargs)
        for topic, msgtype in self._expected.items():
            self._subscribe(topic, msgtype, reliable=True)
        for topic, (msgtype, durability) in ALWAYS.items():
            if topic not in self._subs and (only is None or topic in only):
                self._subscribe(topic, msgtype, reliable=True, durability=durability)
        self._start_health(diagnostics)
        self.create_timer(discovery_period_s, self._discover)
        self.create_timer(flush_period_s, lambda: self._writer.flush(wait=False))
        if reader_thread:
            self._thread = threading.Thread(target=self._read, name="recorder-reader", daemon=True)
            self._thread.start()

    def _start_health(self, wanted: bool | None) -> None:
        self._health = SwarmHealth.of_topics(self._expected) \
            if wanted is not False else None
        self._echoes: dict[bytes, None] = {}  # our diagnostics not yet heard back (in order)
        self._diagnostics_pub: Any = None
        if self._health is not None:
            from diagnostic_msgs.msg import DiagnosticArray

            self._diagnostics_pub = self.create_publisher(
                DiagnosticArray, topics.DIAGNOSTICS,
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE))

    def unmatched(self) -> list[str]:
        """Expected topics with no publisher matched yet."""
        return [t for t in self._expected
                if t not in self._tapped and self._subs[t].get_publisher_count() == 0]

    def take_over(self, tapped: dict[str, str]) -> None:
        """Hear ``tapped`` (topic -> type) from host taps (:mod:`swarm_ros.tap`, through
        :meth:`record_tapped`) instead of DDS: their subscriptions go, so that the hosts' DDS
        writers deliver to no reader of ours. Call before anything is published on them."""
        for topic, msgtype in tapped.items():
            if self._only is not None and topic not in self._only or topic in IGNORED_TOPICS:
                continue
            sub = self._subs.get(topic)
            if sub is not None:
                (self._reader_node or self).destroy_subscription(sub)
                self._readers = tuple(r for r in self._readers if r[0] != topic)
            self._subs[topic] = None  # discovery leaves it alone
            self._tapped[topic] = msgtype

    def record_tapped(self, items: list[tuple[str, str, bytes]]) -> int:
        """Record ``(topic, type, cdr_bytes)`` from a host tap, in their order: one log time for
        the batch (read first: what one turn of a host published), then the hook message by
        message, then one write a topic. Topics not taken over are ignored; returns how many
        were recorded."""
        now = self._now_ns()
        hook = self._on_message
        columns: dict[str, tuple[str, list[bytes]]] = {}
        tapped = self._tapped
        for topic, msgtype, data in items:
            if topic not in tapped:
                continue
            if hook is not None:
                hook(topic, data)
            column = columns.get(topic)
            if column is None:
                column = columns[topic] = (msgtype, [])
            column[1].append(data)
        count = 0
        for topic, (msgtype, datas) in columns.items():
            self._write(topic, msgtype, [now] * len(datas), datas)
            count += len(datas)
        self.tapped_received += count
        return count

    def register_expected(self) -> None:
        """Add every matched expected topic to the bag now (before the clock starts), so that the
        work of writing schemas does not land on the first ticks of the run. metadata.yaml is
        rewritten once for all of them (:meth:`BagWriter.deferred_metadata`), not once a topic."""
        with self._writer.deferred_metadata():
            for topic, msgtype in [*self._expected.items(), *self._tapped.items(),
                                   (ROSOUT, ROSOUT_TYPE)]:
                if topic in self._registered:
                    continue
                sub = self._subs.get(topic)
                if topic in self._tapped or (sub is not None and sub.get_publisher_count() > 0):
                    self._register(topic, msgtype)

    def _register(self, topic: str, msgtype: str) -> None:
        """Add the topic to the bag at its first message, when its publishers are known."""
        info = self.get_publishers_info_by_topic(topic)
        type_hash = _rihs01(info[0].topic_type_hash) if info else ""
        qos_text = "".join(offered_qos_yaml(i.qos_profile) for i in info)
        self._writer.add_topic(topic, msgtype, qos_profiles_yaml=qos_text, type_hash=type_hash)
        self._registered.add(topic)

    def _subscribe(self, topic: str, msgtype: str, reliable: bool,
                   durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> None:
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self._depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=durability,
        )
        if self._reader_node is not None:
            sub = self._reader_node.create_subscription(
                message_class(msgtype), topic, lambda _: None, profile, raw=True)
            self._subs[topic] = sub
            self._readers = (*self._readers, (topic, msgtype, sub))  # one atomic swap
            return

        def on_message(data: bytes, topic: str = topic) -> None:
            sub = self._subs[topic]
            if sub is not None:  # else taken over by a tap since (take_over): the tap has it
                self._record(topic, msgtype, sub, data)

        self._subs[topic] = self.create_subscription(
            message_class(msgtype), topic, on_message, profile, raw=True
        )

    def _record(self, topic: str, msgtype: str, sub: Any, first: bytes | None) -> int:
        """Take ``first`` (if given: the executor took it) and what else waits in ``sub`` (up to
        MAX_BATCH), write it as one batch; returns how many.

        Without a hook nothing runs in Python per message but the take: the batch gets one log
        time, read once it is taken (in the reader thread with the wall clock: each message's
        DDS arrival time). With a hook, each message gets its own log time, read before the hook
        sees it (a hook may move the clock, as ``swarm run``'s does)."""
        if self._on_message is not None:
            return self._record_each(topic, msgtype, sub, first, self._on_message)
        taken: list[tuple[bytes, dict[str, int]]] = []
        try:
            with sub.handle:
                take, kind, put = sub.handle.take_message, sub.msg_type, taken.append
                for _ in range(MAX_BATCH - (first is not None)):
                    message = take(kind, True)
                    if message is None:
                        break
                    put(message)
        finally:
            if taken or first is not None:
                now = self._now_ns()
                datas = list(map(_DATA, taken))
                if self._arrival_times:
                    times = list(map(_RECEIVED, map(_INFO, taken)))
                    if 0 in times:  # a middleware that does not say when it received them
                        times = [t or now for t in times]
                else:
                    times = [now] * len(datas)
                if first is not None:
                    datas.insert(0, first)
                    times.insert(0, now)
                self._write(topic, msgtype, times, datas)
        return len(taken) + (first is not None)

    def _record_each(self, topic: str, msgtype: str, sub: Any, first: bytes | None,
                     hook: Callable[[str, bytes], None]) -> int:
        """:meth:`_record` with a hook: log time, then the hook, message by message in order."""
        now, arrival = self._now_ns, self._arrival_times
        times: list[int] = []
        datas: list[bytes] = []
        try:
            if first is not None:
                times.append(now())
                datas.append(first)
                hook(topic, first)
            with sub.handle:
                take, kind = sub.handle.take_message, sub.msg_type
                while len(datas) < MAX_BATCH:
                    taken = take(kind, True)
                    if taken is None:
                        break
                    data, info = taken
                    times.append((arrival and info["received_timestamp"]) or now())
                    datas.append(data)
                    hook(topic, data)
        finally:
            if datas:
                self._write(topic, msgtype, times, datas)
        return len(datas)

    def record_own(self, topic: str, msgtype: str, data: bytes) -> None:
        """Record a message the caller made itself (not heard over DDS), at the log time now."""
        self._append(topic, msgtype, [self._now_ns()], [data])

    def _write(self, topic: str, msgtype: str, times: list[int], datas: list[bytes]) -> None:
        """Record what was heard: the robots' health sees it first (and may close a second,
        publishing and recording its diagnostics before this batch); our own diagnostics heard
        back over DDS are dropped (recorded when made)."""
        health = self._health
        if health is not None:
            if topic in health.watched:
                for data in datas:
                    closed = health.heard(topic, data)
                    if closed is not None:
                        self._diagnose(*closed)
            elif topic == topics.DIAGNOSTICS and self._echoes:
                kept = [(t, d) for t, d in zip(times, datas, strict=True)
                        if not self._heard_back(d)]
                if not kept:
                    return
                times, datas = [t for t, _ in kept], [d for _, d in kept]
        self._append(topic, msgtype, times, datas)

    def _heard_back(self, data: bytes) -> bool:
        """Whether ``data`` is one of our diagnostics coming back (forgotten once it has)."""
        key = bytes(data)
        if key not in self._echoes:
            return False
        del self._echoes[key]
        return True

    def _diagnose(self, stamp_ns: int, statuses: list[Status]) -> None:
        """Publish the robots' statuses on /diagnostics and record them, at the log time now."""
        data = encode(statuses, stamp_ns)
        self._echoes[data] = None
        while len(self._echoes) > OWN_ECHOES:
            del self._echoes[next(iter(self._echoes))]
        self._diagnostics_pub.publish(data)
        self.record_own(topics.DIAGNOSTICS, topics.DIAGNOSTICS_TYPE, data)

    def _append(self, topic: str, msgtype: str, times: list[int], datas: list[bytes]) -> None:
        if topic not in self._registered:
            self._register(topic, msgtype)
        self._writer.write_columns(topic, times, datas)
        self.received += len(datas)

    def _read(self) -> None:
        """The reader thread: wait on every reader, take what is there, nap when busy."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        context = self.context.handle
        wait_set: Any = None
        readers: tuple[tuple[str, str, Any], ...] = ()
        by_pointer: dict[int, tuple[str, str, Any]] = {}
        try:
            while not self._stop.is_set():
                if self._readers is not readers:
                    readers = self._readers
                    wait_set = _rclpy.WaitSet(len(readers), 0, 0, 0, 0, 0, context)
                    by_pointer = {reader[2].handle.pointer: reader for reader in readers}
                if not readers or wait_set is None:
                    self._stop.wait(WAIT_TIMEOUT_NS / 1e9)
                    continue
                wait_set.clear_entities()
                for _, _, sub in readers:
                    wait_set.add_subscription(sub.handle)
                wait_set.wait(WAIT_TIMEOUT_NS)
                taken = 0
                for pointer in wait_set.get_ready_entities("subscription"):
                    topic, msgtype, sub = by_pointer[pointer]
                    taken += self._record(topic, msgtype, sub, None)
                if taken:
                    time.sleep(NAP_S)
        except BagError as exc:
            if not self._stop.is_set():  # a write after close() at shutdown is not an error
                self.reader_error = exc
                self.get_logger().error(f"recorder stopped: {exc}")
        except BaseException as exc:  # noqa: BLE001 - reported, the owner decides
            self.reader_error = exc
            self.get_logger().error(f"recorder stopped: {exc!r}")

    def stop_reader(self) -> None:
        """Stop the reader thread (it writes what it took first); idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def destroy_node(self) -> None:
        self.stop_reader()
        if self._reader_node is not None:
            self._reader_node.destroy_node()
            self._reader_node = None
        super().destroy_node()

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
    was delivered before a stop is still in the readers' queues and gets written. Raises
    BagError if the reader thread had stopped on an error."""
    end = time.monotonic() + max_s
    last, quiet_since = recorder.received, time.monotonic()
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if recorder.received != last:
            last, quiet_since = recorder.received, time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            break
    error = recorder.reader_error  # the reader thread stopped early: say so, once
    if error is not None:
        raise error if isinstance(error, BagError) else BagError(f"recording stopped: {error!r}")
