"""Bag assertions for users' CI: run a topology, then judge it from its bag in a few lines.

Installed as a pytest plugin (entry point ``pytest11``), so any test can ask for ``swarm_run``::

    def test_follower_2_holds_its_slot(swarm_run):
        run = swarm_run("triangle.yaml", duration=20)
        assert run.formation_error("f2", after=10).max() < 0.05

A run is recorded in lockstep by default (reproducible, independent of machine load), with DDS on
loopback and a ROS domain of its own, set in the environment of the run's process only: loading
the plugin changes nothing in the test process. The run's bag stays in pytest's ``tmp_path`` for
inspection. The same judging works on any existing bag: ``SwarmBag(path)``.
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
from typing import Any

import numpy as np

from swarm_ros import dds, topics

# the test process's block of domains, taken in turn by every graph of the test run (the
# fixtures of tests/conftest.py too): two graphs side by side never share one. Only numbers:
# nothing here touches the environment.
_DOMAINS = itertools.cycle(dds.test_domains(os.getpid()))


def next_domain() -> int:
    """The next domain of this test process's block."""
    return next(_DOMAINS)


class SwarmRunError(AssertionError):
    """The run itself failed (a test failure, with the run's last error line)."""


class SwarmBag:
    """A recorded run, judged from its bag alone."""

    def __init__(self, bag_dir: Path | str) -> None:
        self.bag_dir = Path(bag_dir)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """Everything ``swarm report --json`` prints."""
        from bringup_scripts.report import compute

        return compute(self.bag_dir)

    @cached_property
    def series(self) -> dict[str, np.ndarray]:
        """Per topic, rows sorted by stamp (see ``bringup_scripts.report.load_series``)."""
        from bringup_scripts.report import load_series

        return load_series(self.bag_dir)

    @property
    def leader(self) -> str:
        return str(self.metrics.get("leader") or self.metrics["robots"][0])

    def _window(self, t: np.ndarray, after: float, until: float | None) -> np.ndarray:
        keep = t >= after
        if until is not None:
            keep &= t <= until
        if not keep.any():
            raise SwarmRunError(f"{self.bag_dir}: no samples between t = {after} and {until}")
        return keep

    def formation_error(self, follower: str, after: float = 0.0,
                        until: float | None = None) -> np.ndarray:
        """|p_0 + Delta_i - p_i| [m] of ``follower`` at its odometry stamps in the window."""
        odom = self.series[topics.qualified(follower, topics.ODOM)]
        lead = self.series[topics.qualified(self.leader, topics.ODOM)]
        off = self.series[topics.qualified(follower, topics.FORMATION_OFFSET)]
        t = odom[:, 0]
        keep = self._window(t, after, until)
        t = t[keep]
        target = np.column_stack([np.interp(t, lead[:, 0], lead[:, c]) +
                                  np.interp(t, off[:, 0], off[:, c]) for c in (1, 2)])
        return np.hypot(*(target - odom[keep, 1:3]).T)

    def tracking_error(self, after: float = 0.0, until: float | None = None) -> np.ndarray:
        """|p_0 - p_r| [m] of the leader at its odometry stamps in the window."""
        odom = self.series[topics.qualified(self.leader, topics.ODOM)]
        ref = self.series[topics.qualified(self.leader, topics.REFERENCE)]
        keep = self._window(odom[:, 0], after, until)
        t = odom[keep, 0]
        target = np.column_stack([np.interp(t, ref[:, 0], ref[:, c]) for c in (1, 2)])
        return np.hypot(*(target - odom[keep, 1:3]).T)

    def slip_estimate(self, robot: str, at: float | None = None) -> tuple[float, float]:
        """(left, right) slip estimate of ``robot`` at time ``at`` (default: the last one)."""
        est = self.series[topics.qualified(robot, topics.SLIP_ESTIMATE)]
        k = -1 if at is None else int(np.searchsorted(est[:, 0], at, side="right")) - 1
        return float(est[k, 1]), float(est[k, 2])


def _run_bounded(args: list[str], env: dict[str, str], timeout_s: float,
                 what: str = "swarm run") -> subprocess.CompletedProcess:
    """``subprocess.run`` with a time-out after which the run is asked for its stacks (SIGUSR1,
    bringup_scripts/run.py), then killed: the error says where it hung."""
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
              timeout_s: float = 900.0) -> SwarmBag:
    """``swarm run`` in a subprocess (DDS on loopback, its own domain); the recorded bag."""
    domain = next_domain() if domain_id is None else domain_id
    args = [sys.executable, "-m", "bringup_scripts.cli", "run", str(topology), "--duration",
            str(duration), "--out", str(out_dir), "--name", name, "--quiet", "--json", *extra]
    if lockstep:
        args.append("--lockstep")
    proc = _run_bounded(args, dds.environment(domain), timeout_s, f"swarm run {topology}")
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise SwarmRunError(f"swarm run {topology} failed ({proc.returncode}): {last}")
    bag = SwarmBag(out_dir / name)
    bag.__dict__["metrics"] = json.loads(proc.stdout)  # what the run printed, from the same bag
    return bag


try:
    import pytest
except ImportError:  # pragma: no cover - the plugin is only loaded by pytest
    pytest = None  # type: ignore[assignment]

if pytest is not None:

    @pytest.fixture
    def swarm_run(tmp_path: Path) -> Iterator[Callable[..., SwarmBag]]:
        """``swarm_run(topology, duration=20, lockstep=True, extra=())`` -> :class:`SwarmBag`."""
        count = itertools.count()

        def start(topology: str | Path, duration: float = 20.0, **kwargs: Any) -> SwarmBag:
            return run_swarm(topology, tmp_path, duration, name=f"run{next(count)}", **kwargs)

        yield start
