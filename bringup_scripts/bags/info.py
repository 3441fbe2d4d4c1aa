"""``swarm info BAG``: what a bag holds, as ``ros2 bag info`` shows it.

Its files (each with its size and message count), the size of the bag directory, the storage,
the duration, the first and the last message's log times, the message count and, per topic, the
type, count and serialization format. Everything but the storage id and the ROS distro comes
from the MCAP summaries of the files (:func:`bringup_scripts.bags.reader.read_summaries`), not from
metadata.yaml: a bag whose metadata.yaml is gone, or stale, is shown as its files are.

Times are printed in seconds since the epoch and as ISO 8601 date and time in UTC, to the
millisecond (``ros2 bag info`` prints local time): the same text on every machine.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from bringup_scripts.bags.files import bag_metadata
from bringup_scripts.bags.reader import TopicInfo, read_summaries, topic_infos

_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)
_INDENT = " " * 19  # the width of ros2 bag info's labels ("Topic information: ")


@dataclass(frozen=True)
class FileInfo:
    """One MCAP file of a bag: log times of its first and last message (None if it has none)."""

    name: str
    size_bytes: int
    message_count: int
    start_ns: int | None
    end_ns: int | None


@dataclass(frozen=True)
class BagInfo:
    """A bag as ``swarm info`` shows it; times in ns since the epoch, None in an empty bag.

    ``size_bytes`` counts every file of the directory, metadata.yaml included, as rosbag2's
    ``bag_size`` does."""

    path: str
    files: tuple[FileInfo, ...]
    size_bytes: int
    storage_id: str
    ros_distro: str
    start_ns: int | None
    end_ns: int | None
    message_count: int
    topics: tuple[TopicInfo, ...]

    @property
    def duration_ns(self) -> int:
        """Last log time minus first (0 in an empty bag)."""
        return 0 if self.start_ns is None or self.end_ns is None else self.end_ns - self.start_ns


def describe(bag_dir: Path | str) -> BagInfo:
    """What the bag at ``bag_dir`` holds. BagError as :func:`bringup_scripts.bags.reader.read_summaries`
    (not a bag, a listed file missing, a file without a summary)."""
    bag_dir = Path(bag_dir)
    parts = read_summaries(bag_dir)
    files = []
    for path, summary in parts:
        st = summary.statistics
        count = st.message_count if st is not None else 0
        files.append(FileInfo(path.name, path.stat().st_size, count,
                              st.message_start_time if st is not None and count else None,
                              st.message_end_time if st is not None and count else None))
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    meta = bag_metadata(bag_dir)
    return BagInfo(
        path=str(bag_dir), files=tuple(files),
        size_bytes=sum(p.stat().st_size for p in bag_dir.iterdir() if p.is_file()),
        storage_id=str(meta.get("storage_identifier") or "mcap"),
        ros_distro=str(meta.get("ros_distro") or "unknown"),
        start_ns=min(starts, default=None), end_ns=max(ends, default=None),
        message_count=sum(f.message_count for f in files), topics=tuple(topic_infos(parts)))


def seconds_text(ns: int) -> str:
    """``ns`` nanoseconds as seconds with all nine decimals (exact, no float)."""
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def iso_time(ns: int) -> str:
    """``ns`` since the epoch as ISO 8601 UTC date and time, truncated to the millisecond."""
    return (_EPOCH + timedelta(microseconds=ns // 1000)).isoformat(timespec="milliseconds")


def size_text(size_bytes: int) -> str:
    """A size as ros2 bag info writes it: whole bytes, else KiB, MiB, GiB or TiB to 0.1."""
    if size_bytes < 1024:
        return f"{size_bytes} B"
    size = float(size_bytes)
    for unit in ("KiB", "MiB", "GiB", "TiB"):
        size /= 1024.0
        if size < 1024.0 or unit == "TiB":
            break
    return f"{size:.1f} {unit}"


def _time_text(ns: int | None) -> str:
    return "-" if ns is None else f"{iso_time(ns)} ({seconds_text(ns)})"


def _column(label: str, lines: list[str]) -> list[str]:
    """``lines`` under one label, the first beside it and the others indented below it."""
    head = f"{label + ':':<{len(_INDENT)}}"
    return [head + (lines[0] if lines else "")] + [_INDENT + line for line in lines[1:]]


def format_text(info: BagInfo) -> str:
    """The ``ros2 bag info`` layout, with each file's size and message count beside it."""
    files = [f"{f.name}  ({size_text(f.size_bytes)}, {f.message_count} messages)"
             for f in info.files]
    topics = [f"Topic: {t.name} | Type: {t.msgtype or '(no schema)'} | Count: {t.message_count} "
              f"| Serialization Format: {t.serialization_format}" for t in info.topics]
    lines = [*_column("Files", files),
             *_column("Bag size", [size_text(info.size_bytes)]),
             *_column("Storage id", [info.storage_id]),
             *_column("ROS Distro", [info.ros_distro]),
             *_column("Duration", [seconds_text(info.duration_ns) + "s"]),
             *_column("Start", [_time_text(info.start_ns)]),
             *_column("End", [_time_text(info.end_ns)]),
             *_column("Messages", [str(info.message_count)]),
             *_column("Topic information", topics)]
    return "\n".join(lines)


def _time_fields(name: str, ns: int | None) -> dict[str, Any]:
    return {f"{name}_ns": ns, f"{name}_s": None if ns is None else ns / 1e9,
            f"{name}_iso": None if ns is None else iso_time(ns)}


def to_dict(info: BagInfo) -> dict[str, Any]:
    """The same as :func:`format_text`, JSON-ready; sizes in bytes, times in ns and s."""
    return {
        "bag": info.path,
        "files": [{"path": f.name, "size_bytes": f.size_bytes, "message_count": f.message_count,
                   "start_ns": f.start_ns, "end_ns": f.end_ns} for f in info.files],
        "size_bytes": info.size_bytes, "storage_id": info.storage_id,
        "ros_distro": info.ros_distro,
        "duration_ns": info.duration_ns, "duration_s": info.duration_ns / 1e9,
        **_time_fields("start", info.start_ns), **_time_fields("end", info.end_ns),
        "message_count": info.message_count,
        "topics": [{"name": t.name, "type": t.msgtype, "message_count": t.message_count,
                    "serialization_format": t.serialization_format} for t in info.topics],
    }


def to_json(info: BagInfo) -> str:
    return json.dumps(to_dict(info), indent=2)
