"""A bag whose writer died made readable again: :func:`recover_bag` (``swarm recover``)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from itertools import groupby
from pathlib import Path
from typing import Any

from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from bringup_scripts.bags.files import (
    EMPTY_START_NS,
    STATE_KEY,
    BagError,
    bag_files,
    bag_metadata,
    dump_yaml,
    write_bag_metadata,
)
from bringup_scripts.bags.writer import BagWriter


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
    write_bag_metadata(bag_dir, merged, dump_yaml)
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
                w.add_topic(tm["name"], tm["type"], qos_profiles_yaml=dump_yaml(qos) if qos else "",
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
    start = min((s for s, _ in timed), default=EMPTY_START_NS)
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
