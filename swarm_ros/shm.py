"""Shared-memory segments that killed processes leave behind, and their removal.

Every Fast DDS participant creates a shared-memory segment (``/dev/shm/fastrtps_<16 hex>``, up to
the ``segment_size`` of ``localhost.xml``: 8 MiB) and holds an exclusive ``flock`` on its lock
file (the same name with ``_el``) for as long as it lives. A participant that exits cleanly
removes both; one that is SIGKILLed (fault injection, a test that kills a hung run, a crash)
leaves both for good. On a CI machine that runs the integration tests every day they add up:
on the development VM, 643 of them held 1.7 GB of RAM-backed ``/dev/shm`` after two weeks.

:func:`remove_stale_segments` removes the segments whose lock nobody holds, which is the test
Fast DDS's own ``fastdds shm clean`` makes. It leaves alone:

- segments whose lock is held (a live participant, of any program);
- lock files younger than ``min_age_s`` (a participant between creating its lock file and
  locking it, microseconds apart, is not mistaken for a dead one);
- port files (``fastrtps_port<N>``): they are small, and named by the domain's port numbers,
  so a participant starting now may be opening the very same one; ``fastdds shm clean`` (on a
  full ROS install) removes those when nothing runs.

No rclpy import: ``swarm run`` calls it before its participant exists and after its hosts stopped.
"""
from __future__ import annotations

import fcntl
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

SHM_DIR = Path("/dev/shm")
MIN_AGE_S = 1.0
# Fast DDS 2.x names them fastrtps_, 3.x fastdds_: a participant segment and its exclusive lock
_SEGMENT_LOCK = re.compile(r"^(?:fastrtps|fastdds)_[0-9a-f]{16}_el$")


@dataclass(frozen=True)
class Removed:
    """What :func:`remove_stale_segments` removed: segments, and the memory they held [bytes]."""

    segments: int = 0
    bytes: int = 0

    def __bool__(self) -> bool:
        return self.segments > 0

    def describe(self) -> str:
        return (f"removed {self.segments} stale Fast DDS shared-memory segment"
                f"{'' if self.segments == 1 else 's'} ({self.bytes / 1e6:.1f} MB) left by killed "
                "processes")


def stale_segments(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S) -> list[Path]:
    """The lock files of ``shm_dir``'s participant segments that are at least ``min_age_s`` old
    and locked by nobody: dead participants'."""
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return []
    now = time.time()
    stale = []
    for name in names:
        if not _SEGMENT_LOCK.match(name):
            continue
        lock = shm_dir / name
        try:
            if now - lock.stat().st_mtime >= min_age_s and _unlocked(lock):
                stale.append(lock)
        except OSError:  # gone meanwhile
            continue
    return stale


def remove_stale_segments(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S) -> Removed:
    """Remove every segment of :func:`stale_segments` with its lock file; never raises (a file
    that vanishes or cannot be removed is skipped: another cleaner, or a user without the
    right, may be at work)."""
    segments = freed = 0
    for lock in stale_segments(shm_dir, min_age_s):
        segment = lock.with_name(lock.name[:-3])
        size = _allocated(segment)
        try:
            segment.unlink(missing_ok=True)
            lock.unlink(missing_ok=True)
        except OSError:
            continue
        segments += 1
        freed += size
    return Removed(segments, freed)


def _unlocked(lock: Path) -> bool:
    """Whether nobody holds a lock on ``lock`` (taken and released at once to find out)."""
    fd = os.open(lock, os.O_RDONLY)  # no O_CREAT: a lock file gone meanwhile stays gone
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    finally:
        os.close(fd)  # releases the lock if we took it
    return True


def _allocated(path: Path) -> int:
    """Memory a tmpfs file holds (its allocated blocks; a segment is sparse), 0 if gone."""
    try:
        return path.stat().st_blocks * 512
    except OSError:
        return 0
