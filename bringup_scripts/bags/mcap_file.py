"""The MCAP writing a bag needs, faster than ``mcap.writer`` where a recorder needs it (see
:class:`McapFile`); :class:`bringup_scripts.bags.writer.BagWriter` writes through it."""

from __future__ import annotations

import bisect
import os
import queue
import struct
import threading
import zlib
from collections.abc import Callable, Iterable, Sequence
from functools import lru_cache
from itertools import accumulate, chain, repeat
from typing import Any, BinaryIO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC, CompressionType

from bringup_scripts.bags.files import BagError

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


class McapFile:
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

    def flush(self, then: Callable[[], None] | None = None, sync: bool = True) -> None:
        """Finish the open chunk (if it holds a message), flush the file to the OS and, with
        ``sync``, fsync it; then call ``then`` (in the file thread)."""
        self.finish_chunk()
        durable = sync

        def sync_job() -> None:
            self._stream.flush()
            if durable:
                os.fsync(self._stream.fileno())
            if then is not None:
                then()

        self._submit(sync_job)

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
