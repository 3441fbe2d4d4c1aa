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


def write_map_bag(out: Path, source: Path | None = None, *, topology_copy: bool = True) -> Path:
    """A synthetic bag with slip maps, without a graph: the messages of ``source`` (default the
    golden triangle bag) and, every second, ``/leader/slip_map`` and ``/f1/slip_map`` knowing the
    cells the leader has driven through (left side: 1.2 where x < 2 m, else 1.5; right side 1.5,
    unknown where x >= 4 m; f1's map knows the left side only), serialized by rclpy as the
    controllers publish them. ``topology_copy``: keep the bag's topology copy, with a
    ``slip_map: {}`` section appended (as ``swarm run`` of such a topology does)."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from bringup_scripts.bags.reader import bag_topics, read_messages, read_raw
    from bringup_scripts.bags.writer import BagWriter
    from bringup_scripts.bringup.options import TOPOLOGY_COPY
    from bringup_scripts.report import golden
    from formation_core.slipmap import MapGrid, SlipMap
    from swarm_ros import slip_map, topics

    source = golden.GOLDEN_DIR / "triangle" if source is None else source
    grid = MapGrid()
    odom = [(m.log_time_ns, m.message.pose.pose.position.x, m.message.pose.pose.position.y)
            for m in read_messages(source, ["/leader/odom"])]
    maps: list[tuple[str, int, bytes]] = []
    seen: set[int] = set()
    for k, (t_ns, x, y) in enumerate(odom):
        cell = int(grid.cell_of(x, y))
        if cell >= 0:
            seen.add(cell)
        if k % 50 or not seen:  # 50 Hz odometry: one map a second
            continue
        slip = np.full((grid.cells, 2), 1.5)
        variance = np.full_like(slip, np.inf)
        stamp = np.full_like(slip, -np.inf)
        cells = np.array(sorted(seen))
        cx, _ = grid.centre(cells)
        slip[cells, 0] = np.where(np.atleast_1d(cx) < 2.0, 1.2, 1.5)
        variance[cells, 0] = 1e-4
        variance[cells, 1] = np.where(np.atleast_1d(cx) < 4.0, 1e-4, np.inf)
        stamp[cells] = t_ns * 1e-9
        stamp[~np.isfinite(variance)] = -np.inf
        for robot in ("leader", "f1"):
            if robot == "f1":
                variance[:, 1], stamp[:, 1] = np.inf, -np.inf
            msg = slip_map.to_message(SlipMap(slip, variance.copy(), stamp), grid, t_ns)
            maps.append((topics.qualified(robot, topics.SLIP_MAP), t_ns, serialize_message(msg)))
    with BagWriter(out) as writer:
        for topic, msgtype in bag_topics(source).items():
            writer.add_topic(topic, msgtype)
        for robot in ("leader", "f1"):
            writer.add_topic(topics.qualified(robot, topics.SLIP_MAP), topics.SLIP_MAP_TYPE)
        for m in read_raw(source):
            writer.write(m.topic, m.log_time_ns, m.data)
        for topic, t_ns, data in maps:
            writer.write(topic, t_ns, data)
    if topology_copy and (source / TOPOLOGY_COPY).is_file():
        (out / TOPOLOGY_COPY).write_text((source / TOPOLOGY_COPY).read_text() + "slip_map: {}\n")
    return out
