"""Bag assertions for users' CI: run a topology, then judge it from its bag in a few lines.

Installed as a pytest plugin (entry point ``pytest11``), so any test can ask for ``swarm_run``::

    def test_follower_2_holds_its_slot(swarm_run):
        run = swarm_run("triangle.yaml", duration=20)
        assert run.formation_error("f2", after=10).max() < 0.05

A run is recorded in lockstep by default (reproducible, independent of machine load), with DDS on
loopback and a ROS domain of its own, set in the environment of the run's process only: loading
the plugin changes nothing in the test process. The run's bag stays in pytest's ``tmp_path`` for
inspection. The same judging works on any existing bag: ``SwarmBag(path)``, or
``SwarmBag(path, topology=FILE)`` for a bag that does not carry its topology (docs/testing.md).
"""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm_ros import dds, topics

if TYPE_CHECKING:
    from formation_core.topology import Topology

# the test process's block of domains, taken in turn by every graph of the test run (the
# fixtures of tests/conftest.py too): two graphs side by side never share one. Only numbers:
# nothing here touches the environment.
_DOMAINS = itertools.cycle(dds.test_domains(os.getpid()))


def next_domain() -> int:
    """The next domain of this test process's block."""
    return next(_DOMAINS)


class SwarmRunError(AssertionError):
    """The run itself failed (a test failure, with the run's last error line)."""


class SwarmBagError(AssertionError):
    """A bag cannot answer what was asked (a topic or the topology missing); one line that names
    the bag. An ``AssertionError``, so that pytest reports it as the test's failure."""


class SwarmBag:
    """A recorded run, judged from its bag alone.

    ``topology``: the run's topology file (or a shipped name, ``triangle.yaml``) for a bag that
    does not carry its copy (``swarm_topology.yaml``, written by ``swarm run``); given, it is used
    instead of the copy. Nothing is read until a method needs it.
    """

    def __init__(self, bag_dir: Path | str, topology: Path | str | None = None) -> None:
        self.bag_dir = Path(bag_dir)
        self.topology_path = None if topology is None else Path(topology)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """Everything ``swarm report --json`` prints."""
        from bringup_scripts.bags.files import BagError
        from bringup_scripts.report.metrics import ReportError, compute

        try:
            return compute(self.bag_dir)
        except (BagError, ReportError, OSError) as exc:
            raise self._failure(exc) from None

    @cached_property
    def series(self) -> dict[str, np.ndarray]:
        """Per topic, rows sorted by stamp (see ``bringup_scripts.report.metrics.load_series``)."""
        from bringup_scripts.bags.files import BagError
        from bringup_scripts.report.metrics import ReportError, load_series

        try:
            return load_series(self.bag_dir)
        except (BagError, ReportError, OSError) as exc:
            raise self._failure(exc) from None

    def _failure(self, exc: Exception) -> SwarmBagError:
        """``exc`` (a reader's or the report's one line) as this bag's failure."""
        text = str(exc)
        return SwarmBagError(text if text.startswith(str(self.bag_dir)) else f"{self.bag_dir}: {text}")

    @cached_property
    def topology(self) -> Topology | None:
        """The run's topology: the file given, else the bag's copy; None when there is neither."""
        from bringup_scripts.bringup import topology_file
        from bringup_scripts.bringup.options import TOPOLOGY_COPY
        from formation_core.topology import TopologyError

        source = self.topology_path
        if source is None:
            source = self.bag_dir / TOPOLOGY_COPY
            if not source.is_file():
                return None
        try:
            return topology_file.load(source)
        except TopologyError as exc:
            raise self._failure(exc) from None

    def _topology(self, needed_by: str) -> Topology:
        from bringup_scripts.bringup.options import TOPOLOGY_COPY

        if self.topology is None:
            raise SwarmBagError(
                f"{self.bag_dir}: {needed_by} needs the run's topology, and the bag has no "
                f"{TOPOLOGY_COPY} (not recorded by swarm run?): give it, "
                "SwarmBag(path, topology=FILE)")
        return self.topology

    def _topic(self, topic: str, needed_by: str) -> np.ndarray:
        rows = self.series.get(topic)
        if rows is None or len(rows) == 0:
            raise SwarmBagError(f"{self.bag_dir}: no {topic} messages in the bag ({needed_by} "
                                "needs them)")
        return rows

    @property
    def leader(self) -> str:
        """The leader's name: the topology's; without one, the robot with a reference topic."""
        if self.topology is not None:
            return self.topology.leader.name
        suffix = "/" + topics.REFERENCE
        leaders = sorted(t[1:-len(suffix)] for t in self.series if t.endswith(suffix))
        if len(leaders) != 1:
            from bringup_scripts.bringup.options import TOPOLOGY_COPY

            raise SwarmBagError(
                f"{self.bag_dir}: which robot leads? the bag has no {TOPOLOGY_COPY} and "
                f"{len(leaders)} /<robot>/{topics.REFERENCE} topics: give the topology, "
                "SwarmBag(path, topology=FILE)")
        return leaders[0]

    def _window(self, t: np.ndarray, after: float, until: float | None,
                topic: str) -> np.ndarray:
        keep = t >= after
        if until is not None:
            keep &= t <= until
        if not keep.any():
            span = f"[{after:g}, {until:g}]" if until is not None else f"t >= {after:g}"
            raise SwarmBagError(f"{self.bag_dir}: no {topic} samples in {span} s (the bag has "
                                f"them from {t[0]:g} to {t[-1]:g} s)")
        return keep

    def formation_error(self, follower: str, after: float = 0.0,
                        until: float | None = None) -> np.ndarray:
        """|p_0 + Delta_i - p_i| [m] of ``follower`` at its odometry stamps in [after, until] [s].

        The slot Delta_i comes from the topology (in the follower's ``offset_frame``: rotated by
        the leader's recorded heading in the leader frame), not from what the follower publishes.
        """
        topo = self._topology("formation_error")
        names = [r.name for r in topo.followers]
        if follower not in names:
            raise SwarmBagError(f"{self.bag_dir}: {follower!r} is not a follower of topology "
                                f"{topo.name} (followers: {', '.join(names)})")
        what = f"formation_error({follower!r})"
        odom = self._topic(topics.qualified(follower, topics.ODOM), what)
        lead = self._topic(topics.qualified(topo.leader.name, topics.ODOM), what)
        t = odom[:, 0]
        keep = self._window(t, after, until, topics.qualified(follower, topics.ODOM))
        t = t[keep]
        target = np.column_stack([np.interp(t, lead[:, 0], lead[:, c]) for c in (1, 2)])
        target += self._slots(topo, follower, t, lead)
        return np.hypot(*(target - odom[keep, 1:3]).T)

    def _slots(self, topo: Topology, follower: str, t: np.ndarray,
               lead: np.ndarray) -> np.ndarray:
        """The world-frame offset (n, 2) [m] of ``follower``'s slot at stamps ``t``.

        The topology gives the shapes; a runtime switch (``swarm formation NAME``) is in the bag
        only as the offset the follower publishes, so that says *which* of the topology's shapes
        holds at each stamp (the nearest one), never where the slot is.
        """
        from bringup_scripts.bringup.formation import shape_offsets
        from formation_core.follower import OffsetFrame
        from formation_core.metrics import resample
        from swarm_ros import params

        frame = OffsetFrame(topo.robot(follower).controller_overrides.get(
            "offset_frame", params.node_defaults(params.FOLLOWER)["offset_frame"]))
        shapes = [shape_offsets(topo, name)
                  for name in ("initial", "line", *(name for name, _ in topo.formations))]
        # (k, 2): each distinct offset of the follower's, the initial one first
        local = np.array(list(dict.fromkeys(s[follower] for s in shapes if follower in s)))
        if frame is OffsetFrame.LEADER:
            theta = resample(t, lead[:, 0], lead[:, 3:4], angle_columns=(0,))[:, 0]
            c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
            slots = np.stack([c * local[:, 0] - s * local[:, 1],
                              s * local[:, 0] + c * local[:, 1]], axis=-1)  # (n, k, 2)
        else:
            slots = np.broadcast_to(local, (len(t), *local.shape))
        published = self.series.get(topics.qualified(follower, topics.FORMATION_OFFSET))
        if len(local) == 1 or published is None or len(published) == 0:
            return np.array(slots[:, 0, :])
        used = resample(t, published[:, 0], published[:, 1:3])
        nearest = np.argmin(np.sum((slots - used[:, None, :]) ** 2, axis=-1), axis=1)
        return np.array(slots[np.arange(len(t)), nearest, :])

    def tracking_error(self, after: float = 0.0, until: float | None = None) -> np.ndarray:
        """|p_0 - p_r| [m] of the leader at its odometry stamps in [after, until] [s]."""
        leader = self.leader
        odom = self._topic(topics.qualified(leader, topics.ODOM), "tracking_error")
        ref = self._topic(topics.qualified(leader, topics.REFERENCE), "tracking_error")
        keep = self._window(odom[:, 0], after, until, topics.qualified(leader, topics.ODOM))
        t = odom[keep, 0]
        target = np.column_stack([np.interp(t, ref[:, 0], ref[:, c]) for c in (1, 2)])
        return np.hypot(*(target - odom[keep, 1:3]).T)

    def slip_estimate(self, robot: str, at: float | None = None) -> tuple[float, float] | None:
        """(left, right) slip ratio estimate of ``robot`` [1] in force at time ``at`` [s] (the
        latest sample stamped at or before it; default: the last one); None before the first."""
        est = self._topic(topics.qualified(robot, topics.SLIP_ESTIMATE),
                          f"slip_estimate({robot!r})")
        k = len(est) - 1 if at is None else int(np.searchsorted(est[:, 0], at, side="right")) - 1
        if k < 0:
            return None
        return float(est[k, 1]), float(est[k, 2])


def check_give_ups(bag: SwarmBag, expect_dropout: bool = False, what: str = "the run") -> None:
    """Raise :class:`SwarmRunError` if the run degraded and the test did not say it would kill a
    robot: the lockstep supervisor stopped waiting for a robot (``metrics["lockstep_give_ups"]``)
    or a robot process crashed (the rest of ``metrics["degraded"]``)."""
    give_ups = bag.metrics.get("lockstep_give_ups") or []
    others = [d for d in bag.metrics.get("degraded") or [] if d.get("name") != topics.LOCKSTEP_STATUS]
    if expect_dropout or not (give_ups or others):
        return
    said = []
    if give_ups:
        said.append("lockstep give-ups: " + ", ".join(f"{g['topic']} at t = {g['t_s']:.2f} s"
                                                      for g in give_ups))
    said += [str(d.get("message", d)).removeprefix("swarm: ") for d in others]
    raise SwarmRunError(f"{what}: the run had {'; '.join(said)}; pass expect_dropout=True if the "
                        "test kills a robot")


def _run_bounded(args: list[str], env: dict[str, str], timeout_s: float,
                 what: str = "swarm run") -> subprocess.CompletedProcess:
    """``subprocess.run`` with a time-out after which the run is asked for its stacks (SIGUSR1,
    bringup_scripts/bringup/processes.py), then killed: the error says where it hung."""
    with subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            proc.kill()
            out, err = proc.communicate()
            raise SwarmRunError(f"{what} did not end within {timeout_s:g} s; "
                                f"the end of its stderr, with its stacks:\n{err[-6000:]}"
                                ) from None
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def run_swarm(topology: str | Path, out_dir: Path, duration: float, *, lockstep: bool = True,
              name: str = "run", domain_id: int | None = None, extra: tuple[str, ...] = (),
              timeout_s: float = 900.0, expect_dropout: bool = False) -> SwarmBag:
    """``swarm run`` in a subprocess (DDS on loopback, its own domain, in that process's
    environment only); the recorded bag. Fails if lockstep gave up waiting for a robot, unless
    ``expect_dropout`` (a test that kills robots on purpose)."""
    domain = next_domain() if domain_id is None else domain_id
    args = [sys.executable, "-m", "bringup_scripts.cli", "run", str(topology), "--duration",
            str(duration), "--out", str(out_dir), "--name", name, "--quiet", "--json", *extra]
    if lockstep:
        args.append("--lockstep")
    what = f"swarm run {topology}"
    proc = _run_bounded(args, dds.environment(domain), timeout_s, what)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise SwarmRunError(f"{what} failed ({proc.returncode}): {last}")
    bag = SwarmBag(out_dir / name)
    bag.__dict__["metrics"] = json.loads(proc.stdout)  # what the run printed, from the same bag
    check_give_ups(bag, expect_dropout, what)
    return bag


try:
    import pytest
except ImportError:  # pragma: no cover - the plugin is only loaded by pytest
    pytest = None  # type: ignore[assignment]

if pytest is not None:

    @pytest.fixture
    def swarm_run(tmp_path: Path) -> Iterator[Callable[..., SwarmBag]]:
        """``swarm_run(topology, duration=20, *, lockstep=True, extra=(), expect_dropout=False,
        timeout_s=900, domain_id=None)`` -> :class:`SwarmBag` (bags ``run0``, ``run1``, ... in
        ``tmp_path``)."""
        count = itertools.count()

        def start(topology: str | Path, duration: float = 20.0, **kwargs: Any) -> SwarmBag:
            return run_swarm(topology, tmp_path, duration, name=f"run{next(count)}", **kwargs)

        yield start
