"""Stale Fast DDS shared-memory segments: removed only when dead (swarm_ros/shm.py)."""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from swarm_ros import shm

SEGMENT = "fastrtps_0123456789abcdef"


def _segment(shm_dir: Path, name: str, size: int = 8192, age_s: float = 60.0) -> Path:
    (shm_dir / name).write_bytes(b"x" * size)
    lock = shm_dir / f"{name}_el"
    lock.write_bytes(b"")
    old = time.time() - age_s
    os.utime(lock, (old, old))
    return lock


def test_a_dead_segment_is_removed_with_its_lock(tmp_path: Path) -> None:
    _segment(tmp_path, SEGMENT, size=3 * 4096)
    removed = shm.remove_stale_segments(tmp_path)
    assert (removed.segments, removed.bytes) == (1, 3 * 4096)
    assert os.listdir(tmp_path) == []
    assert "removed 1 stale Fast DDS shared-memory segment (0.0 MB)" in removed.describe()


def test_a_locked_segment_is_kept(tmp_path: Path) -> None:
    lock = _segment(tmp_path, SEGMENT)
    with open(lock, "rb") as held:  # a live participant holds its lock
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert not shm.remove_stale_segments(tmp_path)
        assert sorted(os.listdir(tmp_path)) == [SEGMENT, f"{SEGMENT}_el"]
    assert shm.remove_stale_segments(tmp_path).segments == 1  # released: now it is dead


def test_young_locks_ports_and_other_files_are_kept(tmp_path: Path) -> None:
    _segment(tmp_path, "fastrtps_fedcba9876543210", age_s=0.0)  # between creation and flock
    _segment(tmp_path, "fastrtps_port7413")  # named by port number: may be reopened right now
    (tmp_path / "sem.fastrtps_port7413_mutex").write_bytes(b"")
    _segment(tmp_path, "other_0123456789abcdef")
    before = sorted(os.listdir(tmp_path))
    assert not shm.remove_stale_segments(tmp_path)
    assert sorted(os.listdir(tmp_path)) == before


def test_fast_dds_3_names_and_a_missing_directory(tmp_path: Path) -> None:
    _segment(tmp_path, "fastdds_0123456789abcdef")
    assert shm.remove_stale_segments(tmp_path).segments == 1
    assert not shm.remove_stale_segments(tmp_path / "absent")


def test_a_lock_without_its_segment_is_removed(tmp_path: Path) -> None:
    _segment(tmp_path, SEGMENT)
    (tmp_path / SEGMENT).unlink()
    assert shm.remove_stale_segments(tmp_path) == shm.Removed(1, 0)
    assert os.listdir(tmp_path) == []
