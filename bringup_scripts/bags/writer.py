"""Crash-tolerant rosbag2 (MCAP storage) writing, recovery and reading without rclpy.

A bag is a directory in the layout ROS 2 Jazzy ``ros2 bag record -s mcap`` produces::

    <bag_dir>/metadata.yaml            rosbag2 metadata, version 9
    <bag_dir>/<bag_dir.name>_0.mcap    MCAP, profile "ros2", CDR messages, ros2msg schemas

Messages are the raw CDR bytes rclpy hands to ``raw=True`` subscriptions, so recording
needs no deserialization. The writer finishes the current chunk and flushes the file at
least every ``flush_period_s``; after a SIGKILL, :func:`recover_bag` salvages every intact
chunk and rewrites a complete bag in place.

The writer writes one file; the readers and :func:`recover_bag` also take a bag that rosbag2
split into several (``<bag>_0.mcap``, ``<bag>_1.mcap``, ... in the order metadata.yaml lists
them, each with its own summary, channel and schema ids): every reader reads every file, in
log-time order, and knows a topic by its name. :func:`bag_files` is the one place that knows
which files a bag has.
"""

from __future__ import annotations

import bisect
import contextlib
import heapq
import os
import queue
import re
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import accumulate, chain, groupby, repeat
from operator import attrgetter
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import yaml
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC, CompressionType
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = ["BagError", "BagFile", "BagMessage", "BagWriter", "RawMessage", "TopicInfo", "bag_files",
           "bag_message_counts", "bag_metadata", "bag_topics", "qos_profile_yaml", "read_messages",
           "read_raw", "read_summaries", "recover_bag", "topic_infos"]

LIBRARY = "slipswarm-bag/0.1"
STATE_KEY = "slipswarm_bag_state"  # custom_data marker: provisional | closed | recovered
_EMPTY_START_NS = 2**63 - 1  # rosbag2 writes time_point::max() as the start of an empty bag
_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 dumps it


class BagError(RuntimeError):
    """Bag cannot be created, written, recovered or read."""


def _pick_compression() -> CompressionType:
    for kind, module in ((CompressionType.ZSTD, "zstandard"), (CompressionType.LZ4, "lz4.frame")):
        try:
            __import__(module)  # the same modules mcap.writer needs for these
            return kind
        except ImportError:
            pass
    return CompressionType.NONE


@lru_cache(maxsize=1)
def _typestore() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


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
    return _dump([profile])


class _Dumper(yaml.SafeDumper):
    """Indent block sequences under their key, like yaml-cpp (and so ``ros2 bag``) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        return super().increase_indent(flow, False)

    def ignore_aliases(self, data: Any) -> bool:  # no &id001 anchors for shared sub-dicts
        return True


def _dump(obj: Any) -> str:
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


class _FastDumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):  # type: ignore[misc]
    """libyaml's emitter (5x faster), no anchors; sequences not indented under their key."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _dump_fast(obj: Any) -> str:
    """The same YAML document as :func:`_dump`, formatted less like ``ros2 bag``: for the
    provisional metadata.yaml, rewritten at every registration."""
    return yaml.dump(obj, Dumper=_FastDumper, sort_keys=False, default_flow_style=False)


def _parse_qos(text: str) -> Any:
    """``offered_qos_profiles`` YAML parsed (None if it is not YAML); libyaml's parser if there."""
    if not text:
        return []
    try:
        return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # noqa: S506
    except yaml.YAMLError:
        return None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_bag_metadata(bag_dir: Path, info: dict[str, Any], dump: Callable[[Any], str]) -> None:
    """metadata.yaml of ``bag_dir`` written atomically: ``info`` under rosbag2's key."""
    _atomic_write(bag_dir / "metadata.yaml", dump({"rosbag2_bagfile_information": info}))


# One Message record's fixed part: channel id, sequence, log time, publish time.
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
_MESSAGE_RECORD = 1 + 8 + _MESSAGE_FIELDS  # bytes of a Message record besides its data
_MESSAGE_FORMAT = "BQHIQQ{}s"  # a whole Message record, for data of {} bytes


@lru_cache(maxsize=512)
def _run_struct(size: int, n: int) -> struct.Struct:
    """The Struct of ``n`` Message records whose data have ``size`` bytes each."""
    return struct.Struct("<" + _MESSAGE_FORMAT.format(size) * n)

_INDEX_HEAD = struct.Struct("<BQHI")  # MessageIndex: opcode, record length, channel id, bytes
_QUEUED_JOBS = 64  # chunks waiting for the file thread before writers block (16 MiB at 256 KiB)


def _compressor(kind: CompressionType) -> tuple[str, Callable[[bytearray], bytes] | None]:
    if kind == CompressionType.ZSTD:
        import zstandard

        return "zstd", zstandard.ZstdCompressor().compress  # level 3, as zstandard.compress
    if kind == CompressionType.LZ4:
        import lz4.frame

        return "lz4", lz4.frame.compress
    return "", None


def _record(record: Any) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


class _McapFile:
    """The MCAP writing a bag needs: record for record what ``mcap.writer.Writer`` writes with
    its defaults (chunks holding schemas, channels and messages; a message index per channel
    after each chunk; a summary repeating schemas and channels, with statistics, chunk, attachment
    and metadata indexes and summary offsets; CRCs of chunks and summary), but faster where a
    recorder needs it:

    - a message costs one ``struct.pack`` into the open chunk, not mcap's dozens of Python calls
      (12 us a message, which capped the recorder);
    - with ``background``, one file thread compresses, checksums, writes and fsyncs finished
      chunks (zstandard and zlib release the GIL), so neither the work nor a slow disk stalls
      the thread that takes messages from DDS. Its errors surface at the next call.

    Other records are written by mcap's own record classes. Not thread-safe: :class:`BagWriter`
    holds its lock around every call.
    """

    def __init__(self, stream: BinaryIO, chunk_size: int, compression: CompressionType,
                 background: bool) -> None:
        self._stream = stream
        self._offset = 0  # file thread only, like everything below that touches the stream
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_size = chunk_size
        self._compression, self._compress = _compressor(compression)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_ns = self._end_ns = 0
        # the open chunk: its records, and per channel [log time, offset, log time, offset, ...]
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}
        self._chunk_messages = 0
        self._chunk_start_ns = self._chunk_end_ns = 0
        self._error: BaseException | None = None
        self._jobs: queue.Queue[Callable[[], None] | None] | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._jobs = queue.Queue(maxsize=_QUEUED_JOBS)
            self._thread = threading.Thread(target=self._work, name="bag-file", daemon=True)
            self._thread.start()

    # -- the file thread ---------------------------------------------------------------------
    def _work(self) -> None:
        assert self._jobs is not None
        while True:
            job = self._jobs.get()
            try:
                if job is None:
                    return
                if self._error is None:
                    job()
            except BaseException as exc:  # noqa: BLE001 - kept and raised in the caller
                self._error = exc
            finally:
                self._jobs.task_done()

    def _submit(self, job: Callable[[], None]) -> None:
        self._raise_error()
        if self._jobs is None:
            job()
        else:
            self._jobs.put(job)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise BagError(f"writing the bag failed: {self._error}") from None

    def wait(self) -> None:
        """Return once every submitted job is done (raise what failed)."""
        if self._jobs is not None:
            self._jobs.join()
        self._raise_error()

    def stop(self) -> None:
        """End the file thread (after its queued jobs); idempotent."""
        if self._thread is not None and self._jobs is not None:
            self._jobs.put(None)
            self._thread.join()
            self._thread = None

    def _emit(self, data: bytes | bytearray) -> None:
        self._stream.write(data)
        self._offset += len(data)

    # -- records -------------------------------------------------------------------------------
    def start(self, profile: str, library: str) -> None:
        header = MCAP0_MAGIC + _record(Header(profile, library))
        self._submit(lambda: self._emit(header))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._buf += _record(schema)
        self._maybe_finish_chunk()
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=metadata)
        self._channels.append(channel)
        self._buf += _record(channel)
        self._maybe_finish_chunk()
        return channel.id

    def add_messages(self, channel_id: int, sequence: int,
                     messages: Iterable[tuple[int, int, bytes]]) -> None:
        """Append ``(log_time, publish_time, data)`` messages of one channel, numbered from
        ``sequence``: :meth:`add_columns` with the three columns."""
        rows = list(messages)
        self.add_columns(channel_id, sequence, [m[0] for m in rows], [m[1] for m in rows],
                         [m[2] for m in rows])

    def add_columns(self, channel_id: int, sequence: int, log_times: Sequence[int],
                    publish_times: Sequence[int], datas: Sequence[bytes],
                    bounds: tuple[int, int] | None = None) -> None:
        """Append the messages ``datas`` of one channel (their log and publish times alongside),
        numbered from ``sequence``; ``bounds`` is (min, max) of ``log_times`` if the caller knows
        it. A chunk is finished as soon as it exceeds ``chunk_size``, as ``mcap.writer.Writer``
        does.

        No Python code runs per message: the messages that go into the open chunk are packed,
        headers and data, by one ``struct.pack`` (its format cached when they have one size, the
        common case of a topic) fed by C iterators; their index entries likewise."""
        n = len(datas)
        if n == 0:
            return
        if n == 1:  # a recorder hook's message at a time (lockstep): the same record, less work
            self._add_one(channel_id, sequence, log_times[0], publish_times[0], datas[0])
            return
        buf, limit = self._buf, self._chunk_size
        start = len(buf)
        lens = list(map(len, datas))
        size = lens[0]
        offsets: Sequence[int]
        if lens.count(size) == n:  # one size: the common case
            step = _MESSAGE_RECORD + size
            # messages into this chunk: up to the first that takes it past the limit
            m = n if start + (n - 1) * step <= limit else (
                (limit - start) // step + 1 if start <= limit else 1)
            fmt = _run_struct(size, m)
            offsets = range(start, start + m * step, step)
        else:
            ends = list(accumulate(map(_MESSAGE_RECORD.__add__, lens), initial=start))
            m = min(bisect.bisect_right(ends, limit, 1), n)
            fmt = struct.Struct("<" + "".join(map(_MESSAGE_FORMAT.format, lens[:m])))
            offsets = ends[:m]
        rest: tuple[Sequence[int], Sequence[int], Sequence[bytes]] | None = None
        if m < n:  # the rest goes into the next chunk(s)
            rest = (log_times[m:], publish_times[m:], datas[m:])
            log_times, publish_times, datas, lens = (log_times[:m], publish_times[:m],
                                                      datas[:m], lens[:m])
            bounds = None
        seqs: Sequence[int] = range(sequence, sequence + m)
        if sequence + m > 0x1_0000_0000:  # the uint32 sequence wraps (after 4e9 messages)
            seqs = [s & 0xFFFFFFFF for s in seqs]
        try:
            records = fmt.pack(*chain.from_iterable(zip(
                repeat(Opcode.MESSAGE), map(_MESSAGE_FIELDS.__add__, lens), repeat(channel_id),
                seqs, log_times, publish_times, datas)))
        except struct.error:  # data in another buffer type (memoryview, numpy) than bytes
            records = fmt.pack(*chain.from_iterable(zip(
                repeat(Opcode.MESSAGE), map(_MESSAGE_FIELDS.__add__, lens), repeat(channel_id),
                seqs, log_times, publish_times, map(bytes, datas))))
        buf += records
        # the channel's index in this chunk: log time, offset of the record, per message
        self._index.setdefault(channel_id, []).extend(
            chain.from_iterable(zip(log_times, offsets, strict=True)))
        lo, hi = bounds if bounds is not None else (min(log_times), max(log_times))
        if self._chunk_messages:
            lo, hi = min(lo, self._chunk_start_ns), max(hi, self._chunk_end_ns)
        self._account(channel_id, m, lo, hi)
        if len(buf) > limit:
            self.finish_chunk()
        if rest is not None:
            self.add_columns(channel_id, sequence + m, *rest)

    def _add_one(self, channel_id: int, sequence: int, log_time: int, publish_time: int,
                 data: bytes) -> None:
        """:meth:`add_columns` of one message (bytes for what the general path packs)."""
        buf = self._buf
        start = len(buf)
        size = len(data)
        buf += _run_struct(size, 1).pack(Opcode.MESSAGE, _MESSAGE_FIELDS + size, channel_id,
                                         sequence & 0xFFFFFFFF, log_time, publish_time,
                                         data if type(data) is bytes else bytes(data))
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index.append(log_time)
        index.append(start)
        lo = hi = log_time
        if self._chunk_messages:
            lo, hi = min(lo, self._chunk_start_ns), max(hi, self._chunk_end_ns)
        self._account(channel_id, 1, lo, hi)
        if len(buf) > self._chunk_size:
            self.finish_chunk()

    def _account(self, channel_id: int, n: int, lo: int, hi: int) -> None:
        self._chunk_start_ns, self._chunk_end_ns = lo, hi
        self._chunk_messages += n
        self._start_ns = lo if self._message_count == 0 else min(self._start_ns, lo)
        self._end_ns = max(self._end_ns, hi)
        self._message_count += n
        self._counts[channel_id] = self._counts.get(channel_id, 0) + n

    def _maybe_finish_chunk(self) -> None:
        if len(self._buf) > self._chunk_size:
            self.finish_chunk()

    def finish_chunk(self) -> None:
        """Hand the open chunk (if it holds a message) to the file thread."""
        if not self._chunk_messages:
            return
        sealed = (self._buf, self._index, self._chunk_start_ns, self._chunk_end_ns)
        self._buf, self._index, self._chunk_messages = bytearray(), {}, 0
        self._submit(lambda: self._write_chunk(*sealed))

    def _write_chunk(self, data: bytearray, index: dict[int, list[int]], start_ns: int,
                     end_ns: int) -> None:
        compressed = self._compress(data) if self._compress is not None else bytes(data)
        chunk_start = self._offset
        self._emit(_record(Chunk(
            compression=self._compression, data=compressed, message_start_time=start_ns,
            message_end_time=end_ns, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data))))
        chunk_length = self._offset - chunk_start
        offsets: dict[int, int] = {}
        records = bytearray()
        for channel_id, entries in index.items():
            if not entries:
                continue
            offsets[channel_id] = self._offset + len(records)
            size = 8 * len(entries)
            records += _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + size, channel_id, size)
            records += struct.pack(f"<{len(entries)}Q", *entries)
        self._emit(records)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start_ns, message_end_time=end_ns, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(records), compression=self._compression,
            compressed_size=len(compressed), uncompressed_size=len(data)))

    def flush(self, then: Callable[[], None] | None = None) -> None:
        """Finish the open chunk (if it holds a message), flush the file to the OS and fsync it,
        then call ``then`` (in the file thread)."""
        self.finish_chunk()

        def sync() -> None:
            self._stream.flush()
            os.fsync(self._stream.fileno())
            if then is not None:
                then()

        self._submit(sync)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        record = _record(Metadata(name=name, metadata=data))

        def write() -> None:
            self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record),
                                                        name=name))
            self._emit(record)

        self._submit(write)

    def finish(self) -> None:
        """Last chunk, data end, summary, footer and the closing magic."""
        self.finish_chunk()
        schemas, channels, counts = list(self._schemas), list(self._channels), dict(self._counts)
        count, start_ns, end_ns = self._message_count, self._start_ns, self._end_ns

        def write() -> None:
            self._emit(_record(DataEnd(0)))
            summary_start = self._offset
            statistics = Statistics(
                attachment_count=0, channel_count=len(channels), channel_message_counts=counts,
                chunk_count=len(self._chunk_indexes), message_count=count,
                message_end_time=end_ns, message_start_time=start_ns,
                metadata_count=len(self._metadata_indexes), schema_count=len(schemas))
            groups: list[tuple[Opcode, Sequence[Any]]] = [
                (Opcode.SCHEMA, schemas), (Opcode.CHANNEL, channels),
                (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, self._metadata_indexes)]
            builder = RecordBuilder()
            offsets = []
            for opcode, records in groups:
                group_start = builder.count
                for record in records:
                    record.write(builder)
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + group_start,
                                             group_length=builder.count - group_start))
            summary_offset_start = summary_start + builder.count
            for offset in offsets:
                offset.write(builder)
            summary = builder.end()
            crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                         summary_offset_start), zlib.crc32(summary))
            self._emit(summary)
            self._emit(_record(Footer(summary_start=summary_start,
                                      summary_offset_start=summary_offset_start,
                                      summary_crc=crc)))
            self._emit(MCAP0_MAGIC)

        self._submit(write)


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


class BagWriter:
    """Write a rosbag2 Jazzy bag directory with one chunked, compressed MCAP file.

    Parameters
    ----------
    bag_dir : Path or str
        Bag directory; created if missing, refused if it exists and is not empty.
    chunk_size : int
        Uncompressed bytes after which a chunk is finished regardless of time.
    flush_period_s : float
        Max wall time between chunk finalisation + fsync. Checked in :meth:`write`;
        call :meth:`flush` (``wait=False`` from a timer) to also cover idle periods.
        Thread-safe: one lock serialises :meth:`write`, :meth:`flush` and :meth:`close`.
        Finished chunks are compressed, written and fsynced by a file thread of the
        writer, so :meth:`write` never waits for the disk (unless 64 chunks are queued).
    """

    def __init__(self, bag_dir: Path | str, *, chunk_size: int = 256 * 1024,
                 flush_period_s: float = 1.0) -> None:
        bag_dir = Path(bag_dir)
        if bag_dir.exists() and (not bag_dir.is_dir() or any(bag_dir.iterdir())):
            raise BagError(f"refusing to write bag into non-empty path {bag_dir}")
        bag_dir.mkdir(parents=True, exist_ok=True)
        name = f"{bag_dir.name}_0.mcap"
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
        self._mcap = _McapFile(self._file, chunk_size, _pick_compression(),
                               background=state == "provisional")
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._last_flush = time.monotonic()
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
                    msgdef = _typestore().generate_msgdef(msgtype, ros_version=2)[0]
                type_hash = type_hash or _typestore().hash_rihs01(msgtype)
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
        """Finish the open chunk and push it to the OS and the disk (``fsync``); with
        ``wait=False``, return at once (:attr:`flushed_message_count` tells when it is done)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()
        if wait:
            self._mcap.wait()

    def _flush_locked(self) -> None:
        count = self._count

        def done() -> None:
            self._flushed_count = max(self._flushed_count, count)

        self._mcap.flush(then=done)
        self._last_flush = time.monotonic()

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
        """Messages guaranteed on disk, i.e. written before the last flush."""
        return self._flushed_count

    def topic_stats(self) -> dict[str, tuple[int, int | None, int | None]]:
        """Per topic ``(count, first_log_ns, last_log_ns)``; times are None while empty."""
        return {t: (i.count, i.first_ns, i.last_ns) for t, i in self._topics.items()}

    # ----------------------------------------------------------------- closing
    def _metadata(self) -> dict[str, Any]:
        firsts = [i.first_ns for i in self._topics.values() if i.first_ns is not None]
        start = min(firsts) if firsts else _EMPTY_START_NS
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
        _write_bag_metadata(self.bag_dir, self._metadata(),
                            _dump_fast if self._state == "provisional" else _dump)

    def _finish_file(self, state: str) -> None:
        self._closed = True
        self._state = state
        try:
            self._mcap.finish_chunk()
            # like rosbag2_storage_mcap: the bag metadata is also embedded as a "rosbag2" record
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump(self._metadata())})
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


# ------------------------------------------------------------------------- files
# libyaml's safe loader when PyYAML has it (the same documents, about 10x faster than the pure
# Python one: a 32-topic metadata.yaml took 0.1 s, a share of every swarm report)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_TRAILING_INDEX = re.compile(r"^(.*?)(\d+)$")


def _safe_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader


def bag_metadata(bag_dir: Path | str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of the bag's metadata.yaml; empty if the file
    is missing or is not rosbag2 metadata (a bag whose recorder was killed may have none)."""
    try:
        info = _safe_yaml((Path(bag_dir) / "metadata.yaml").read_text())
        info = info["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return {}
    return info if isinstance(info, dict) else {}


def _file_order(path: Path) -> tuple[str, int, str]:
    """Sort key of a bag's MCAP files found without metadata.yaml: rosbag2 names them
    ``<bag>_<index>.mcap``, so by name before the index, then by the index as a number (``_10``
    after ``_9``)."""
    match = _TRAILING_INDEX.match(path.stem)
    return (match[1], int(match[2]), path.name) if match else (path.stem, -1, path.name)


def bag_files(bag_dir: Path | str) -> list[Path]:
    """The MCAP files of a bag in their order: those metadata.yaml lists (``relative_file_paths``,
    rosbag2's order of recording), else every ``*.mcap`` of the directory by index.

    Raises
    ------
    BagError
        Not a directory, no MCAP file, a listed file missing, or a storage other than MCAP.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: " + ("not a bag directory" if bag_dir.exists()
                                         else "no such bag directory"))
    info = bag_metadata(bag_dir)
    storage = info.get("storage_identifier") or "mcap"
    if storage != "mcap":
        raise BagError(f"{bag_dir}: storage {storage!r}; only MCAP bags can be read")
    listed = info.get("relative_file_paths")
    if isinstance(listed, list) and listed and all(isinstance(p, str) for p in listed):
        paths = [bag_dir / Path(p).name for p in listed]
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise BagError(f"{bag_dir}: missing {', '.join(missing)}, listed in metadata.yaml")
        return paths
    paths = sorted((p for p in bag_dir.glob("*.mcap") if p.is_file()), key=_file_order)
    if not paths:
        raise BagError(f"{bag_dir}: not a bag (no metadata.yaml listing its files, no .mcap file)")
    return paths


# ---------------------------------------------------------------------- recovery
def _salvage(path: Path) -> tuple[dict[int, Schema], dict[int, Channel], list[Message], bool]:
    """Read records in file order until the first damaged one; True if the footer was reached."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete = False
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True, record_size_limit=1 << 31).records:
                # a chunk is taken whole or not at all: CRC-checked before any of it is used
                for r in breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        messages.append(r)
            complete = True
        except Exception:  # noqa: BLE001 - any decode error marks the end of intact data
            pass
    return schemas, channels, messages, complete


def recover_bag(bag_dir: Path | str) -> int:
    """Rebuild a bag whose writer died and return its message count.

    Every intact chunk of every file is salvaged; each file is rewritten next to itself and
    atomically replaces it, one file at a time, then metadata.yaml is (listing every file, with
    the total count). A bag that is not provisional and whose files are complete and hold the
    count metadata.yaml states is left alone.
    """
    bag_dir = Path(bag_dir)
    paths = bag_files(bag_dir)
    info = bag_metadata(bag_dir)
    if (info.get("custom_data") or {}).get(STATE_KEY) != "provisional":
        # (a second read of each file if the bag does need recovery: the messages of one file
        # at a time are held in memory, not the whole bag's)
        scans = [_salvage(path) for path in paths]
        count = sum(len(messages) for _, _, messages, _ in scans)
        if all(complete for *_, complete in scans) and info.get("message_count") == count:
            return count
        del scans
    files = [_rewrite_file(bag_dir, path, info) for path in paths]
    merged = _merge_metadata(files)
    merged["custom_data"] = {STATE_KEY: "recovered"}
    _write_bag_metadata(bag_dir, merged, _dump)
    return int(merged["message_count"])


def _rewrite_file(bag_dir: Path, path: Path, info: dict[str, Any]) -> dict[str, Any]:
    """Salvage one file of the bag and write it again in place; its metadata as a bag of its own
    (as :meth:`BagWriter._metadata` gives it)."""
    schemas, channels, messages, _ = _salvage(path)
    tmp = path.with_name(path.name + ".recover.tmp")
    w = BagWriter.__new__(BagWriter)  # same writer, but into tmp and with no provisional state
    w._open(bag_dir, tmp, path.name, 4 * 1024 * 1024, float("inf"), "recovered")
    try:
        for ch in channels.values():
            schema = schemas.get(ch.schema_id)
            if schema is None:
                raise BagError(f"{path.name}: channel {ch.topic} has no schema")
            w.add_topic(ch.topic, schema.name, msgdef=schema.data.decode(),
                        qos_profiles_yaml=ch.metadata.get("offered_qos_profiles", ""),
                        type_hash=ch.metadata.get("topic_type_hash", ""))
        # topics registered but never written only live in the provisional metadata.yaml
        for tm in (t.get("topic_metadata", {}) for t in info.get("topics_with_message_count", [])):
            qos = tm.get("offered_qos_profiles")
            # an unknown type cannot get a schema, and such a topic had no data anyway
            with contextlib.suppress(BagError, KeyError):
                w.add_topic(tm["name"], tm["type"], qos_profiles_yaml=_dump(qos) if qos else "",
                            type_hash=tm.get("type_description_hash", ""))
        # in file order, a run of messages of one channel at a time (one write for the run)
        for cid, run in groupby((m for m in messages if m.channel_id in channels),
                                key=lambda m: m.channel_id):
            batch = list(run)
            w._append(channels[cid].topic, [m.log_time for m in batch],
                      [m.publish_time for m in batch], [m.data for m in batch])
        w._finish_file("recovered")
    except BaseException:
        w._file.close()
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return w._metadata()


def _merge_metadata(files: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The metadata of a bag from its files' own (each as :meth:`BagWriter._metadata` writes a
    one-file bag's), in order: files listed in turn, counts summed per topic, the start and the
    end of all. One file's is returned as it is."""
    timed = [(f["starting_time"]["nanoseconds_since_epoch"], f["duration"]["nanoseconds"])
             for f in files if f["message_count"]]
    start = min((s for s, _ in timed), default=_EMPTY_START_NS)
    end = max((s + d for s, d in timed), default=start)
    topics: dict[str, dict[str, Any]] = {}
    for f in files:
        for t in f["topics_with_message_count"]:
            name = t["topic_metadata"]["name"]
            if name in topics:
                topics[name]["message_count"] += t["message_count"]
            else:
                topics[name] = {"topic_metadata": t["topic_metadata"],
                                "message_count": t["message_count"]}
    merged = dict(files[0])
    merged.update(duration={"nanoseconds": end - start},
                  starting_time={"nanoseconds_since_epoch": start},
                  message_count=sum(f["message_count"] for f in files),
                  topics_with_message_count=list(topics.values()),
                  relative_file_paths=[p for f in files for p in f["relative_file_paths"]],
                  files=[entry for f in files for entry in f["files"]])
    return merged


# ----------------------------------------------------------------------- reading
@dataclass(frozen=True)
class BagMessage:
    """One deserialized message: ``message`` is a rosbags typestore dataclass instance."""

    topic: str
    msgtype: str
    log_time_ns: int
    message: Any


class BagFile(NamedTuple):
    """One MCAP file of a bag and its summary (schemas, channels, statistics, chunk indexes)."""

    path: Path
    summary: Summary


class TopicInfo(NamedTuple):
    """A topic of a bag over all its files: ``msgtype`` is empty for a channel without a schema
    (not decodable, never written by :class:`BagWriter`)."""

    name: str
    msgtype: str
    message_count: int
    serialization_format: str


def _file_summary(path: Path) -> Summary:
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception as exc:  # noqa: BLE001 - truncated files fail in many ways
        raise BagError(f"{path}: unreadable summary ({exc}); run recover_bag() first") from None
    if summary is None:
        raise BagError(f"{path}: no summary; run recover_bag() first")
    return summary


def read_summaries(bag_dir: Path | str) -> list[BagFile]:
    """Every file of the bag (:func:`bag_files`) with its MCAP summary, in order.

    Raises
    ------
    BagError
        As :func:`bag_files`, or a file without a readable summary (its writer died: recover).
    """
    return [BagFile(path, _file_summary(path)) for path in bag_files(bag_dir)]


def topic_infos(files: Sequence[BagFile]) -> list[TopicInfo]:
    """The topics of ``files`` in order of appearance, channels of one topic in different files
    taken as one (each file numbers its channels and schemas its own way): counts summed, from
    the files' statistics records. BagError if files disagree on a topic's type."""
    found: dict[str, TopicInfo] = {}
    where: dict[str, str] = {}
    for path, s in files:
        counts = s.statistics.channel_message_counts if s.statistics else {}
        for cid, c in s.channels.items():
            schema = s.schemas.get(c.schema_id)
            msgtype = schema.name if schema is not None else ""
            known = found.get(c.topic)
            if known is None:
                found[c.topic] = TopicInfo(c.topic, msgtype, counts.get(cid, 0), c.message_encoding)
                where[c.topic] = path.name
                continue
            if known.msgtype != msgtype:
                raise BagError(f"{path.parent}: topic {c.topic} is {known.msgtype or 'untyped'} in "
                               f"{where[c.topic]} but {msgtype or 'untyped'} in {path.name}")
            found[c.topic] = known._replace(message_count=known.message_count + counts.get(cid, 0))
    return list(found.values())


def bag_topics(bag_dir: Path | str) -> dict[str, str]:
    """Map topic -> message type, from the MCAP summaries of every file of the bag (a channel
    without a schema, which cannot be decoded or published, is left out)."""
    return {t.name: t.msgtype for t in topic_infos(read_summaries(bag_dir)) if t.msgtype}


def bag_message_counts(bag_dir: Path | str) -> dict[str, int]:
    """Map topic -> message count over every file of the bag, from the MCAP statistics records."""
    return {t.name: t.message_count for t in topic_infos(read_summaries(bag_dir))}


def read_messages(bag_dir: Path | str,
                  topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield messages of ``topics`` (all if None) of every file of the bag in log-time order,
    deserialized with the rosbags Jazzy typestore; types it lacks are registered from the bag's
    own schemas."""
    files = read_summaries(bag_dir)
    store = _typestore()
    missing = {s.name: s.data.decode() for _, summary in files for s in summary.schemas.values()
               if s.name not in store.types}
    if missing:
        store = get_typestore(Stores.ROS2_JAZZY)
        for name, text in missing.items():
            store.register(get_types_from_msg(text, name))  # text includes its dependencies
    deserialize = store.deserialize_cdr
    wanted = None if topics is None else set(topics)
    for schema, channel, msg in _iter_files(files, wanted):
        if schema is None:
            continue  # a channel without a schema cannot be decoded (never written by us)
        yield BagMessage(channel.topic, schema.name, msg.log_time,
                         deserialize(msg.data, schema.name))


class RawMessage(NamedTuple):
    """One message as recorded: CDR bytes, ready to publish again (replay). A named tuple:
    read_raw makes one per message, and a frozen dataclass costs several times more to build."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def read_raw(bag_dir: Path | str, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
    """Yield the serialized messages of ``topics`` (all if None) of every file of the bag in
    log-time order."""
    wanted = None if topics is None else set(topics)
    for schema, channel, msg in _iter_files(read_summaries(bag_dir), wanted):
        if schema is not None:
            data = msg.data
            yield RawMessage(channel.topic, schema.name, msg.log_time,
                             data if type(data) is bytes else bytes(data))


_Triple = tuple[Schema | None, Channel, "Message | _ChunkMessage"]


def _time_range(summary: Summary) -> tuple[int, int] | None:
    """(first, last) log time of a file's messages, None if it has none: from its statistics,
    else its chunk indexes; (0, 2**64) if it says neither (it overlaps anything)."""
    st = summary.statistics
    if st is not None:
        return (st.message_start_time, st.message_end_time) if st.message_count else None
    if summary.chunk_indexes:
        return (min(c.message_start_time for c in summary.chunk_indexes),
                max(c.message_end_time for c in summary.chunk_indexes))
    return (0, 2**64)


def _iter_files(files: Sequence[BagFile], wanted: set[str] | None) -> Iterator[_Triple]:
    """Log-time ordered (schema, channel, message) triples of every file; channels and schemas
    are each file's own, so a topic is known by its name.

    Each file is read by :func:`_iter_log_order`. A split recording's files follow each other in
    time (each ends no later than the next starts): they are read one after the other, one file
    open at a time. Files whose times overlap are merged (stable: a tie keeps the files' order,
    then each file's own)."""
    ranges = [r for r in map(_time_range, (s for _, s in files)) if r is not None]
    if all(a[1] <= b[0] for a, b in zip(ranges, ranges[1:], strict=False)):
        for path, summary in files:
            with open(path, "rb") as f:
                yield from _iter_log_order(f, summary, wanted)
        return
    with contextlib.ExitStack() as stack:
        yield from heapq.merge(*(_iter_log_order(stack.enter_context(open(path, "rb")), summary,
                                                 wanted) for path, summary in files),
                               key=_triple_log_time)


def _triple_log_time(triple: _Triple) -> int:
    return triple[2].log_time


def _iter_log_order(f: BinaryIO, summary: Summary,
                    wanted: set[str] | None
                    ) -> Iterator[tuple[Schema | None, Channel, Message | _ChunkMessage]]:
    """Log-time ordered (schema, channel, message) triples.

    Recorded bags have chunks whose time ranges do not overlap; then each chunk is read
    once and sorted on its own (stable, so ties keep file order), which is cheaper than
    mcap's general k-way merge. Anything else goes through mcap's ordered reader.
    """
    chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time,
                                                          c.chunk_start_offset))
    if not chunks or any(a.message_end_time > b.message_start_time
                         for a, b in zip(chunks, chunks[1:], strict=False)):
        yield from make_reader(f).iter_messages(topics=wanted, log_time_order=True)
        return
    ids = {cid for cid, c in summary.channels.items() if wanted is None or c.topic in wanted}
    for ci in chunks:
        if ci.message_index_offsets and not ids.intersection(ci.message_index_offsets):
            continue
        msgs = _chunk_messages(f, ci, ids)
        msgs.sort(key=_LOG_TIME)
        for m in msgs:
            channel = summary.channels[m.channel_id]
            yield summary.schemas.get(channel.schema_id), channel, m


class _ChunkMessage(NamedTuple):
    """A Message record of a chunk: what the readers use of mcap's ``Message``."""

    channel_id: int
    log_time: int
    data: bytes


_LOG_TIME = attrgetter("log_time")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_messages(f: BinaryIO, ci: ChunkIndex, ids: set[int]) -> list[_ChunkMessage]:
    """The messages of ``ids`` in the chunk ``ci`` points at, in file order.

    Parsed with ``struct`` over the decompressed records: mcap's own chunk reader builds a
    stream object and a dataclass a record, about 15 us a message (most of ``swarm report``'s
    time on a 96k-message bag); this is about 1 us. Layout: MCAP spec, Chunk and Message.
    """
    f.seek(ci.chunk_start_offset + 9)  # skip opcode + record length
    raw = f.read(ci.chunk_length - 9)
    try:
        _, _, size, _, name_length = _CHUNK_HEAD.unpack_from(raw, 0)
        at = _CHUNK_HEAD.size
        compression = raw[at:at + name_length].decode()
        at += name_length
        (length,) = struct.unpack_from("<Q", raw, at)
        data = raw[at + 8:at + 8 + length]
    except (struct.error, UnicodeDecodeError) as exc:
        raise BagError(f"chunk at byte {ci.chunk_start_offset} is truncated or corrupt") from exc
    try:
        if compression == "zstd":
            import zstandard

            data = zstandard.decompress(data, size)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(data)
        elif compression:
            raise BagError(f"unknown compression {compression!r}")
    except Exception as exc:  # noqa: BLE001 - zstandard and lz4 raise their own kinds
        raise BagError(f"chunk at byte {ci.chunk_start_offset} cannot be read: {exc}") from None
    out: list[_ChunkMessage] = []
    put, head, message = out.append, _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    at, end = 0, len(data)
    message_op = int(Opcode.MESSAGE)
    try:
        while at < end:
            opcode, length = head(data, at)
            body = at + 9
            if opcode == message_op:
                channel, _, log_time, _ = message(data, body)
                if channel in ids:
                    put(_ChunkMessage(channel, log_time, data[body + 22:body + length]))
            at = body + length
    except struct.error:
        at = end + 1
    if at != end:
        raise BagError(f"chunk at byte {ci.chunk_start_offset} is corrupt: a record runs past "
                       "its end")
    return out
