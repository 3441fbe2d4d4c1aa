"""Test session setup: DDS on loopback and a distinct ROS_DOMAIN_ID for this run (and each test).

The domain of a run is derived from the process id, so that two test runs on one machine (or a test
run beside a demo) do not hear each other; each graph test takes the next id of the run's block.
"""
from __future__ import annotations

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from bringup_scripts.testing import next_domain
from swarm_ros import dds

REPO = Path(__file__).resolve().parents[1]
# Compiled batch kernels (batch_engine/kernel.py) are built afresh by each test run, in a
# directory of its own: the user's cache is neither read nor filled, and building is tested.
_KERNELS = tempfile.mkdtemp(prefix="swarm-kernels-")
os.environ["SWARM_KERNEL_CACHE"] = _KERNELS
atexit.register(shutil.rmtree, _KERNELS, ignore_errors=True)
# Domains are split in blocks of 10: a run owns one block for its graph tests.
_BLOCK = dds.test_domains(os.getpid())
dds.configure(_BLOCK[0])


class _UnmarkedDdsError(Exception):
    """A test not marked ``graph`` tried to start DDS."""


@pytest.fixture(autouse=True)
def _dds_only_in_graph_tests(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """A test that starts DDS (a process with the project's DDS environment, or an rclpy context
    in this process) must be marked ``graph``: `make test-fast` deselects those, and relies on
    the marker being right. Unmarked, the attempt fails the test with one line."""
    if request.node.get_closest_marker("graph") is not None:
        return

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise _UnmarkedDdsError(f"{request.node.nodeid} starts DDS but is not marked graph "
                         "(add @pytest.mark.graph)")

    monkeypatch.setattr(dds, "environment", refuse)
    import rclpy.context

    monkeypatch.setattr(rclpy.context.Context, "init", refuse)


@pytest.fixture
def domain_id() -> int:
    """A ROS domain of this test run's own block, for one graph test."""
    return next_domain()


@pytest.fixture
def second_domain_id(domain_id: int) -> int:
    """Another domain of the block, for a test that runs two graphs side by side."""
    return next_domain()


def swarm(*args: str, domain: int, timeout: float = 300.0, **kwargs) -> subprocess.CompletedProcess:
    """Run the ``swarm`` CLI in a subprocess with DDS on loopback, bounded in time."""
    return subprocess.run(
        [sys.executable, "-m", "bringup_scripts.cli", *args],
        env=dds.environment(domain), cwd=REPO, capture_output=True, text=True, timeout=timeout,
        **kwargs,
    )


# Longest first: the measured seconds of the slowest tests (setup + call + teardown), refreshed
# with tests/tools/durations.py from a run with --durations=0. pytest-xdist hands tests out in
# collection order, so a long test collected last keeps one worker busy while the other idles;
# sorted longest first, the short tests fill in at the end and both workers finish together.
# Only the order comes from this file: a stale or missing entry changes no result.
DURATIONS = Path(__file__).with_name("durations.json")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    seconds = json.loads(DURATIONS.read_text()) if DURATIONS.is_file() else {}

    def measured(item: pytest.Item) -> float:
        nodeid = item.nodeid  # pytest-xdist's loadgroup may have appended "@<group>"
        if item.get_closest_marker("xdist_group") is not None:
            nodeid = nodeid.rsplit("@", 1)[0]
        return seconds.get(nodeid, 0.0)

    items.sort(key=lambda item: -measured(item))  # stable: the rest keep collection order


@pytest.fixture(scope="session")
def fresh_triangle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The golden triangle scenario (triangle.yaml, 20 s, lockstep, every default) run afresh,
    once for the tests that judge it (mark them ``xdist_group("fresh_triangle")``, so one worker
    makes it): tests/test_golden.py holds it to its golden bag, tests/test_swarm_graph.py to the
    formation's promises and to the numpy model."""
    from bringup_scripts.report import golden

    return golden.record("triangle", tmp_path_factory.mktemp("fresh_triangle"), next_domain())


def children(pid: int) -> list[int]:
    """The pids of the running child processes of ``pid`` (from /proc: a run's host processes)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out
