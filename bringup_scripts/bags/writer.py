"""Crash-tolerant rosbag2 (MCAP storage) writing without rclpy: :class:`BagWriter`.

The writer writes one file of a bag (layout: :mod:`bringup_scripts.bags.files`). It finishes the
current chunk and hands the file to the OS at least every ``flush_period_s`` (50 ms: what a killed
process loses), and fsyncs it every ``sync_period_s`` (what a power cut loses); after a SIGKILL,
:func:`bringup_scripts.bags.recover.recover_bag` (``swarm recover``) salvages every intact chunk and
rewrites a complete bag in place.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType

from bringup_scripts.bags.files import (
    EMPTY_START_NS,
    STATE_KEY,
    BagError,
    dump_yaml,
    dump_yaml_fast,
    typestore,
    write_bag_metadata,
)
from bringup_scripts.bags.mcap_file import McapFile

LIBRARY = "slipswarm-bag/0.1"
_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 dumps it


def _pick_compression() -> CompressionType:
    for kind, module in ((CompressionType.ZSTD, "zstandard"), (CompressionType.LZ4, "lz4.frame")):
        try:
            __import__(module)  # the same modules mcap.writer needs for these
            return kind
        except ImportError:
            pass
    return CompressionType.NONE


def qos_profile_yaml(*, reliability: str = "reliable", durability: str = "volatile",
                     history: str = "keep_last", depth: int = 10) -> str:
    """One offered QoS profile as rosbag2 Jazzy serializes it (channel ``offered_qos_profiles``).

    Policy names are rmw's (``best_effort``, ``transient_local``, ``keep_all``, ...);
    deadline/lifespan/lease are RMW_DURATION_INFINITE, as publishers report by default.
    """
    profile = {"history": history, "depth": depth, "reliability": reliability,
               "durability": durability, "deadline": dict(_INFINITE),
               "lifespan": dict(_INFINITE), "liveliness": "automatic",
               "liveliness_lease_duration": dict(_INFINITE),
               "avoid_ros_namespace_conventions": False}
    return dump_yaml([profile])


def _parse_qos(text: str) -> Any:
    """``offered_qos_profiles`` YAML parsed (None if it is not YAML); libyaml's parser if there."""
    if not text:
        return []
    try:
        return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # noqa: S506
    except yaml.YAMLError:
        return None


@dataclass
class _Topic:
    msgtype: str
    channel_id: int
    qos_yaml: str
    qos: list[Any]  # qos_yaml parsed once: metadata.yaml is dumped from it, often
    type_hash: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


FLUSH_PERIOD_S = 0.05  # what a SIGKILL of the recording process may lose, at most (wall time)


class BagWriter:
    """Write a rosbag2 Jazzy bag directory with one chunked, compressed MCAP file.

    Parameters
    ----------
    bag_dir : Path or str
        Bag directory; created if missing, refused if it exists and is not empty.
    chunk_size : int
        Uncompressed bytes after which a chunk is finished regardless of time.
    flush_period_s : float
        Max wall time between chunk finalisation + a write to the OS (a SIGKILL of this
        process loses no more). Checked in :meth:`write`; call :meth:`flush` (``wait=False``
        from a timer) to also cover idle periods.
    sync_period_s : float
        Max wall time between two fsyncs of the file (a power cut loses no more).
        Thread-safe: one lock serialises :meth:`write`, :meth:`flush` and :meth:`close`.
        Finished chunks are compressed, written and fsynced by a file thread of the
        writer, so :meth:`write` never waits for the disk (unless 64 chunks are queued).
    """

    sync_period_s = 1.0  # a writer opened by a recovery (no __init__) keeps this

    def __init__(self, bag_dir: Path | str, *, chunk_size: int = 256 * 1024,
                 flush_period_s: float = FLUSH_PERIOD_S, sync_period_s: float = 1.0) -> None:
        bag_dir = Path(bag_dir)
        if bag_dir.exists() and (not bag_dir.is_dir() or any(bag_dir.iterdir())):
            raise BagError(f"refusing to write bag into non-empty path {bag_dir}")
        bag_dir.mkdir(parents=True, exist_ok=True)
        name = f"{bag_dir.name}_0.mcap"
        self.sync_period_s = float(sync_period_s)
        self._open(bag_dir, bag_dir / name, name, chunk_size, flush_period_s, "provisional")

    def _open(self, bag_dir: Path, mcap_path: Path, file_name: str, chunk_size: int,
              flush_period_s: float, state: str) -> None:
        self.bag_dir, self.file_name, self._state = bag_dir, file_name, state
        self.flush_period_s = float(flush_period_s)
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._count = self._flushed_count = 0
        self._closed = False
        # metadata.yaml behind the registered topics: held back inside deferred_metadata(), and
        # written before any message of such a topic reaches the MCAP file
        self._metadata_stale = False
        self._defer_depth = 0
        self._file = open(mcap_path, "wb")  # noqa: SIM115 - lives until close()
        # a live recording writes from a file thread; a recovery, all at once, need not
        self._mcap = McapFile(self._file, chunk_size, _pick_compression(),
                               background=state == "provisional")
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._last_flush = self._last_sync = time.monotonic()
        if state == "provisional":
            self._write_metadata()
            self.flush()  # header on disk: a killed bag still starts with valid MCAP magic

    # ------------------------------------------------------------------ writing
    def add_topic(self, topic: str, msgtype: str, *, qos_profiles_yaml: str = "",
                  type_hash: str = "", msgdef: str | None = None) -> None:
        """Register ``topic`` with ROS type ``msgtype`` (e.g. ``nav_msgs/msg/Odometry``).

        While the bag is provisional, metadata.yaml is rewritten to list the new topic before this
        returns (after a SIGKILL, :func:`recover_bag` finds even a topic that never had a message
        there); inside :meth:`deferred_metadata`, once for all the topics of the block. To
        register many topics, use that (one rewrite, not one per topic: a rewrite costs O(topics)).

        Parameters
        ----------
        qos_profiles_yaml : str
            Offered QoS profiles in rosbag2's YAML form (see :func:`qos_profile_yaml`);
            empty means unknown (rosbag2 then offers its default QoS on playback).
        type_hash : str
            RIHS01 type hash; computed from the Jazzy typestore when empty.
        msgdef : str, optional
            Full concatenated ``ros2msg`` definition, for types the typestore lacks.

        Raises
        ------
        BagError
            Topic known with another type, unknown type, bad QoS YAML, or writer closed.
        """
        with self._lock:
            self._check_open()
            if (known := self._topics.get(topic)) is not None:
                if known.msgtype != msgtype:
                    raise BagError(f"topic {topic} already recorded as {known.msgtype}, "
                                   f"not {msgtype}")
                return
            try:
                if msgdef is None:
                    msgdef = typestore().generate_msgdef(msgtype, ros_version=2)[0]
                type_hash = type_hash or typestore().hash_rihs01(msgtype)
            except Exception as exc:  # rosbags raises several types for unknown msgtypes
                raise BagError(f"unknown message type {msgtype!r} for {topic}: {exc}") from None
            qos = _parse_qos(qos_profiles_yaml)
            if not isinstance(qos, list):
                raise BagError(f"qos_profiles_yaml for {topic} is not a YAML list")
            if msgtype not in self._schemas:
                self._schemas[msgtype] = self._mcap.register_schema(
                    name=msgtype, encoding="ros2msg", data=msgdef.encode())
            cid = self._mcap.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype],
                metadata={"offered_qos_profiles": qos_profiles_yaml,
                          "topic_type_hash": type_hash})
            self._topics[topic] = _Topic(msgtype, cid, qos_profiles_yaml, qos, type_hash)
            if self._state == "provisional":
                self._metadata_stale = True
                if not self._defer_depth:
                    self._write_stale_metadata()

    @contextlib.contextmanager
    def deferred_metadata(self) -> Iterator[None]:
        """Register many topics with one metadata.yaml rewrite: :meth:`add_topic` calls inside
        the block (from any thread) leave it to the end of the block, which rewrites it once.

        The crash-safety contract holds meanwhile: a message of a topic not yet listed makes
        :meth:`write` / :meth:`write_batch` rewrite metadata.yaml first, so the file lists every
        topic that can have messages in the MCAP before any of them is written. Nestable."""
        with self._lock:
            self._defer_depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._defer_depth -= 1
                if not self._defer_depth and not self._closed:
                    self._write_stale_metadata()

    def _write_stale_metadata(self) -> None:
        """(Lock held.) Rewrite metadata.yaml if a topic was registered since the last write."""
        if self._metadata_stale:
            self._write_metadata()
            self._metadata_stale = False

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Append one CDR message (with its 4-byte encapsulation header), as rclpy's
        ``raw=True`` subscriptions deliver it. BagError on unknown topic, negative time,
        or a closed writer. ``publish_time_ns`` defaults to ``log_time_ns``."""
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        self._append(topic, (log_time_ns,), (publish,), (data,))

    def write_batch(self, topic: str, messages: Sequence[tuple[int, bytes]]) -> None:
        """Append ``(log_time_ns, data)`` messages of one topic (publish time = log time) under
        one lock. Errors as :meth:`write`."""
        if messages:
            times = [t for t, _ in messages]
            self._append(topic, times, times, [d for _, d in messages])

    def write_columns(self, topic: str, log_times_ns: Sequence[int],
                      datas: Sequence[bytes]) -> None:
        """Append the messages ``datas`` of one topic with their log times (publish time = log
        time) under one lock: what the recorder takes from a reader at once, in the form that
        costs no Python work per message. Errors as :meth:`write`."""
        if len(log_times_ns) != len(datas):
            raise BagError(f"{len(log_times_ns)} log times for {len(datas)} messages on {topic}")
        if datas:
            self._append(topic, log_times_ns, log_times_ns, datas)

    def _append(self, topic: str, log_times: Sequence[int], publish_times: Sequence[int],
                datas: Sequence[bytes]) -> None:
        lo, hi = min(log_times), max(log_times)
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if info is None:
                raise BagError(f"write to unregistered topic {topic}")
            if lo < 0:
                raise BagError(f"negative log time {lo} on {topic}")
            if self._metadata_stale:  # the topic registered in a deferred_metadata() block
                self._write_stale_metadata()
            self._mcap.add_columns(info.channel_id, info.count, log_times, publish_times, datas,
                                   (lo, hi))
            n = len(datas)
            info.count += n
            self._count += n
            first, last = info.first_ns, info.last_ns
            info.first_ns = lo if first is None else min(first, lo)
            info.last_ns = hi if last is None else max(last, hi)
            if time.monotonic() - self._last_flush >= self.flush_period_s:
                self._flush_locked()

    def flush(self, wait: bool = True) -> None:
        """Finish the open chunk and push it to the OS, and to the disk (``fsync``) when the
        last fsync is ``sync_period_s`` old or ``wait`` is set; with ``wait=False``, return at
        once (:attr:`flushed_message_count` tells when it is done)."""
        with self._lock:
            if not self._closed:
                self._flush_locked(sync=wait)
        if wait:
            self._mcap.wait()

    def _flush_locked(self, sync: bool = False) -> None:
        count = self._count
        now = time.monotonic()
        sync = sync or now - self._last_sync >= self.sync_period_s

        def done() -> None:
            self._flushed_count = max(self._flushed_count, count)

        self._mcap.flush(then=done, sync=sync)
        self._last_flush = now
        if sync:
            self._last_sync = now

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.bag_dir} is closed")

    # ----------------------------------------------------------------- stats
    @property
    def message_count(self) -> int:
        """Total messages written (accepted by :meth:`write`)."""
        return self._count

    @property
    def flushed_message_count(self) -> int:
        """Messages that survive a kill of this process, i.e. written before the last flush."""
        return self._flushed_count

    def topic_stats(self) -> dict[str, tuple[int, int | None, int | None]]:
        """Per topic ``(count, first_log_ns, last_log_ns)``; times are None while empty."""
        return {t: (i.count, i.first_ns, i.last_ns) for t, i in self._topics.items()}

    # ----------------------------------------------------------------- closing
    def _metadata(self) -> dict[str, Any]:
        firsts = [i.first_ns for i in self._topics.values() if i.first_ns is not None]
        start = min(firsts) if firsts else EMPTY_START_NS
        end = max((i.last_ns for i in self._topics.values() if i.last_ns is not None),
                  default=start)
        duration = {"nanoseconds": end - start}
        starting = {"nanoseconds_since_epoch": start}
        return {
            "version": 9, "storage_identifier": "mcap",
            "duration": duration, "starting_time": starting, "message_count": self._count,
            "topics_with_message_count": [
                {"topic_metadata": {
                    "name": t, "type": i.msgtype, "serialization_format": "cdr",
                    "offered_qos_profiles": i.qos,
                    "type_description_hash": i.type_hash},
                 "message_count": i.count} for t, i in self._topics.items()],
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": starting,
                       "duration": duration, "message_count": self._count}],
            "custom_data": {STATE_KEY: self._state}, "ros_distro": "jazzy",
        }

    def _write_metadata(self) -> None:
        # a provisional bag's file is rewritten at every registration: the fast dumper; the
        # final one (closed, recovered) formatted like ros2 bag's
        write_bag_metadata(self.bag_dir, self._metadata(),
                            dump_yaml_fast if self._state == "provisional" else dump_yaml)

    def _finish_file(self, state: str) -> None:
        self._closed = True
        self._state = state
        try:
            self._mcap.finish_chunk()
            # like rosbag2_storage_mcap: the bag metadata is also embedded as a "rosbag2" record
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(self._metadata())})
            self._mcap.finish()
            self._mcap.flush()
            self._mcap.wait()
        finally:
            self._mcap.stop()
            self._file.close()

    def close(self) -> None:
        """Write summary + indexes, close the MCAP and write the final metadata.yaml."""
        with self._lock:
            if self._closed:
                return
            self._finish_file("closed")
            self._write_metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
