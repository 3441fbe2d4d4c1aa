"""Reading a bag without rclpy: its files' summaries and topics, and its messages in log-time
order, raw (CDR bytes, to publish again) or deserialized with the rosbags Jazzy typestore.

Every reader reads every file of a bag (:func:`bringup_scripts.bags.files.bag_files`), in
log-time order, and knows a topic by its name.
"""

from __future__ import annotations

import contextlib
import heapq
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, ChunkIndex, Message, Schema
from mcap.summary import Summary
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bringup_scripts.bags.files import BagError, bag_files, typestore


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
        raise BagError(f"{path}: unreadable summary ({exc}): the recording was cut; run "
                       f"'swarm recover {path.parent}' first") from None
    if summary is None:
        raise BagError(f"{path}: no summary: the recording was cut; run "
                       f"'swarm recover {path.parent}' first")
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
    store = typestore()
    schemas = {s.name: s.data.decode() for _, summary in files for s in summary.schemas.values()}
    if any(name not in store.types for name in schemas):
        store = get_typestore(Stores.ROS2_JAZZY)  # Jazzy's, and every other type from the bag
        for name, text in schemas.items():
            if name not in store.types:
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
