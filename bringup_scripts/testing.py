"""Bag assertions for users' CI: run a topology, then judge it from its bag in a few lines.

Installed as a pytest plugin (entry point ``pytest11``), so any test can ask for ``swarm_run``::

    def test_follower_2_holds_its_slot(swarm_run):
        run = swarm_run("triangle.yaml", duration=20)
        assert run.formation_error("f2", after=10).max() < 0.05

A run is recorded in lockstep by default (reproducible, independent of machine load), with DDS on
loopback and a ROS domain of its own (an exported ``ROS_DOMAIN_ID``, else one of this test
process's block), set in the environment of the run's process only: loading the plugin changes
nothing in the test process. The run's bag stays in pytest's ``tmp_path`` for inspection;
``module_swarm_run`` is the same for a fixture shared by a test file. The same judging works on any
existing bag: ``SwarmBag(path)``, ``SwarmBag(golden_bag("triangle"))``, or
``SwarmBag(path, topology=FILE)`` for a bag that does not carry its topology. What ``metrics`` and
``series`` hold: :data:`METRICS`, :data:`SERIES` (docs/testing.md is generated from them). A
:class:`SwarmBagError` is its test's failure in one line (``pytest_runtest_makereport``).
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


class SwarmRunError(AssertionError):
    """The run itself failed (a test failure, with the run's last error line)."""


def next_domain() -> int:
    """The next domain of this test process's block."""
    return next(_DOMAINS)


# ROS_DOMAIN_ID as exported when pytest started (the plugin loads before any conftest, which may
# set the variable for its own nodes): every run of the fixtures takes it. pytest-xdist workers
# get the controller's (``pytest_configure_node``), not what a conftest left in their environment.
_EXPORTED_DOMAIN = os.environ.get("ROS_DOMAIN_ID")
_WORKER_INPUT_KEY = "slipswarm_exported_domain"


def exported_domain(text: str | None) -> int | None:
    """The domain an exported ``ROS_DOMAIN_ID`` of value ``text`` asks for (None: not exported,
    or empty); a value that is no domain is a :class:`SwarmRunError` in one line."""
    if text is None or not text.strip():
        return None
    try:
        domain = int(text)
    except ValueError:
        domain = -1
    if not 0 <= domain <= dds.MAX_DOMAIN_ID:
        raise SwarmRunError(f"ROS_DOMAIN_ID={text!r} (exported): a ROS domain is an integer in "
                            f"0..{dds.MAX_DOMAIN_ID}")
    return domain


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

    def observer_error(self, follower: str, after: float = 0.0, until: float | None = None,
                       component: str = "position") -> np.ndarray:
        """How far ``follower``'s observer is from the leader's recorded state, at the stamps of
        its valid estimates in [after, until] [s]: ``component`` ``position`` |(x, y) - p_0| [m],
        ``heading`` |theta - theta_0| wrapped [rad], ``v`` [m/s] or ``omega`` [rad/s] (absolute
        errors). The leader's odometry is interpolated at the estimates' stamps, as the report's
        ``observer_error`` metrics are computed."""
        from formation_core.metrics import resample

        columns = {"position": None, "heading": 2, "v": 3, "omega": 4}
        if component not in columns:
            raise SwarmBagError(f"{self.bag_dir}: observer_error component {component!r}: one of "
                                f"{', '.join(columns)}")
        what = f"observer_error({follower!r})"
        est = self._topic(topics.qualified(follower, topics.LEADER_ESTIMATE), what)
        lead = self._topic(topics.qualified(self.leader, topics.ODOM), what)
        t = est[:, 0]
        keep = self._window(t, after, until, topics.qualified(follower, topics.LEADER_ESTIMATE))
        keep &= (t >= lead[0, 0]) & (t <= lead[-1, 0])  # no extrapolation of the leader
        if not keep.any():
            raise SwarmBagError(f"{self.bag_dir}: no {follower}'s estimates within the leader's "
                                f"odometry ({lead[0, 0]:g} to {lead[-1, 0]:g} s)")
        t = t[keep]
        truth = resample(t, lead[:, 0], lead[:, 1:6], angle_columns=(2,))
        error = est[keep, 1:6] - truth
        column = columns[component]
        if column is None:
            return np.hypot(error[:, 0], error[:, 1])
        if component == "heading":
            return np.abs(np.angle(np.exp(1j * error[:, 2])))
        return np.abs(error[:, column])

    def slip_estimate(self, robot: str, at: float | None = None) -> tuple[float, float] | None:
        """(left, right) slip ratio estimate of ``robot`` [1] in force at time ``at`` [s] (the
        latest sample stamped at or before it; default: the last one); None before the first."""
        est = self._topic(topics.qualified(robot, topics.SLIP_ESTIMATE),
                          f"slip_estimate({robot!r})")
        k = len(est) - 1 if at is None else int(np.searchsorted(est[:, 0], at, side="right")) - 1
        if k < 0:
            return None
        return float(est[k, 1]), float(est[k, 2])


# -- what a bag answers: the keys of ``metrics`` and the columns of ``series`` ---------------------
# One place: docs/testing.md's tables are :func:`reference_tables`' output, and
# tests/test_plugin_user.py regenerates them and checks every key and column against what the
# report computes on the golden bags. ``<robot>``: a key per robot (``<follower>``: per follower).

METRICS: dict[str, str] = {
    "bag": "the bag directory (str)",
    "robots": "every robot with a `/<robot>/odom` topic, sorted (list of str)",
    "duration_s": "the last stamp of any topic [s]",
    "degraded": "what degraded during the run, as the supervisor wrote it on `/diagnostics`: "
                "each `{name, robot, message, t_s, ...}` (list)",
    "warnings": "every warning and error on `/diagnostics` and `/rosout`: each `{source, level, "
                "name, robot, message, t_s, until_s, count}` (list)",
    "lockstep_give_ups": "the robots lockstep stopped waiting for: each `{topic, t_s}` (list)",
    "slip_estimate[<robot>].left": "the robot's last slip estimate, left wheel [1]",
    "slip_estimate[<robot>].right": "... right wheel [1]",
    "slip_true[<robot>].left": "the sim's last true slip ratio, left wheel [1] (sim robots only)",
    "slip_true[<robot>].right": "... right wheel [1]",
    "slip_settling_time_s[<robot>]": "from when the estimate stays within 2 % of the true slip "
                                     "[s] (null: never; only where a true slip is recorded)",
    "slip_uncertainty[<robot>].left": "the 1-sigma of the robot's last slip estimate, left wheel "
                                      "[1] (the identifier's filter; robots that identify)",
    "slip_uncertainty[<robot>].right": "... right wheel [1]",
    "slip_uncertainty[<robot>].share": "the share of the identifier's gain in use then, in [0, 1] "
                                       "(0: the evidence was too weak to learn from)",
    "pose_noise[<robot>].position_m": "the last estimate of the robot's pose-source noise, "
                                      "position [m] (1-sigma)",
    "pose_noise[<robot>].heading_rad": "... heading [rad]",
    "pose_noise[<robot>].source": "`estimated` (online) or `declared` (by the topology)",
    "refused_inputs[<robot>].refused_odometry": "odometries the robot's controller refused as no "
        "robot of its kind could give them (issue 26; robots that refused or gated anything)",
    "refused_inputs[<robot>].refused_estimates": "neighbours' estimates (and the leader's "
        "odometries) its observer refused as implausible",
    "refused_inputs[<robot>].gated_estimates": "neighbours' estimates its observer gated: too far "
        "from its own prediction",
    "refused_inputs[<robot>].refused_maps": "neighbours' slip maps its controller refused "
        "(malformed, absurd, on another grid: issue 28)",
    "leader": "the leader: the robot with a `/<robot>/reference` topic",
    "leader_rmse_m": "RMS of the leader's distance to its reference [m]",
    "leader_rmse_after_10s_m": "... after t = 10 s [m] (null for a shorter run)",
    "leader_max_error_m": "the largest distance of the leader to its reference [m]",
    "leader_final_error_m": "... at the leader's last odometry [m]",
    "followers": "every robot with a `/<robot>/leader_estimate` topic (list of str)",
    "follower_rmse_m[<follower>]": "RMS of \\|p_0 + Delta_i - p_i\\| with the offset the follower "
                                   "published (`formation_offset`) [m]",
    "follower_rmse_after_10s_m[<follower>]": "... after t = 10 s [m]",
    "formation_settling_time_s[<follower>]": "from when that error stays within 5 cm [s] (null: never)",
    "formation_rmse_m": "RMS of every follower's formation error, pooled [m]",
    "formation_rmse_after_10s_m": "... after t = 10 s [m]",
    "observer_error[<follower>].position_m_rms_after_2s": "RMS of \\|(x, y) - p_0\\| of the "
        "follower's leader estimate, after t = 2 s [m] (`SwarmBag.observer_error`)",
    "observer_error[<follower>].position_m_max_after_2s": "... its largest value after 2 s [m]",
    "observer_error[<follower>].position_m_settling_time_s": "... from when it stays within 0.03 [s]",
    "observer_error[<follower>].heading_rad_rms_after_2s": "the same for the heading [rad]",
    "observer_error[<follower>].heading_rad_max_after_2s": "[rad]",
    "observer_error[<follower>].heading_rad_settling_time_s": "[s]",
    "observer_error[<follower>].v_m_s_rms_after_2s": "the same for the speed v [m/s]",
    "observer_error[<follower>].v_m_s_max_after_2s": "[m/s]",
    "observer_error[<follower>].v_m_s_settling_time_s": "[s]",
    "observer_error[<follower>].omega_rad_s_rms_after_2s": "the same for the turn rate omega [rad/s]",
    "observer_error[<follower>].omega_rad_s_max_after_2s": "[rad/s]",
    "observer_error[<follower>].omega_rad_s_settling_time_s": "[s]",
    "total_formation_error.mean": "E(t), the sum over followers of \\|(p_i, theta_i) - (p_r + "
                                  "Delta_i, theta_r)\\| against the reference: its mean",
    "total_formation_error.max": "... its largest value",
    "total_formation_error.final": "... its last value",
    "total_formation_error.settling_time_s": "... from when it stays within 5 cm per follower [s]",
}

_ODOMETRY = ("t", "x", "y", "theta", "v", "omega")
# topic (under /<robot>/) -> (message type, the columns of its rows, what it is)
SERIES: dict[str, tuple[str, tuple[str, ...], str]] = {
    topics.ODOM: (topics.ODOM_TYPE, _ODOMETRY, "the pose the laws use (world frame; the sim's "
                  "exact pose where its sensing is noisy or late) and the body twist"),
    "odom_measured": (topics.ODOM_TYPE, _ODOMETRY, "what the controllers saw, where the sim's "
                      "sensing is noisy or late (then `odom` is the truth)"),
    topics.WHEEL_ODOM: (topics.ODOM_TYPE, _ODOMETRY, "the sim's encoder odometry, blind to slip "
                        "(`<robot>/odom` frame)"),
    topics.REFERENCE: (topics.ODOM_TYPE, _ODOMETRY, "the leader's virtual reference robot"),
    topics.SLIP_ESTIMATE: (topics.VECTOR_TYPE, ("t", "left", "right", "z"),
                           "the controller's slip estimate [1] (z unused)"),
    topics.SLIP_TRUE: (topics.VECTOR_TYPE, ("t", "left", "right", "z"), "the sim's true slip [1]"),
    topics.SLIP_UNCERTAINTY: (topics.VECTOR_TYPE, ("t", "left", "right", "share"),
                              "the slip estimate's 1-sigma [1] and the identifier's gain share "
                              "(10 Hz)"),
    topics.POSE_NOISE: (topics.VECTOR_TYPE, ("t", "position_m", "heading_rad", "declared"),
                        "the pose source's noise, estimated online (1 Hz; declared: 1 where the "
                        "topology fixed it)"),
    topics.TRACKING_ERROR: (topics.VECTOR_TYPE, ("t", "x_e", "y_e", "theta_e"),
                            "the leader law's error to its reference [m, m, rad]"),
    topics.FORMATION_ERROR: (topics.VECTOR_TYPE, ("t", "x_e", "y_e", "theta_e"),
                             "the follower law's error to its target [m, m, rad]"),
    topics.FORMATION_OFFSET: (topics.VECTOR_TYPE, ("t", "x", "y", "z"),
                              "the offset the follower uses, world frame [m] (z unused)"),
    topics.SAFETY: (topics.VECTOR_TYPE, ("t", "nearest_m", "constraints", "correction_m_s"),
                    "the safety filter: nearest robot [m] (-1: none), constraints acting, "
                    "\\|u - u_nom\\| [m/s]"),
    topics.REFUSED_ODOMETRY: (topics.VECTOR_TYPE, ("t", "refused", "y", "z"),
                              "odometries the controller refused so far, on the ticks it rose"),
    topics.REFUSED_ESTIMATES: (topics.VECTOR_TYPE, ("t", "refused", "gated", "z"),
                               "estimates the observer refused and gated so far, on the ticks "
                               "a count rose"),
    topics.REFUSED_MAPS: (topics.VECTOR_TYPE, ("t", "refused", "y", "z"),
                          "neighbours' slip maps the controller refused so far, on the steps "
                          "it rose"),
    topics.LEADER_ESTIMATE: (topics.ESTIMATE_TYPE, _ODOMETRY + (
        "x_rate", "y_rate", "theta_rate", "v_rate", "omega_rate"),
        "the follower's estimate of the leader's state and its rates (valid estimates only)"),
}


def reference_tables() -> str:
    """The two tables of docs/testing.md that say what ``metrics`` and ``series`` hold."""
    lines = ["| `metrics` key | what |", "|---|---|"]
    lines += [f"| `{key}` | {what} |" for key, what in METRICS.items()]
    lines += ["", "| `series` topic | type | columns | what |", "|---|---|---|---|"]
    lines += [f"| `/<robot>/{topic}` | `{kind}` | `{', '.join(columns)}` | {what} |"
              for topic, (kind, columns, what) in SERIES.items()]
    return "\n".join(lines) + "\n"


def golden_bag(name: str) -> Path:
    """The golden bag ``name`` (``triangle``, ``leader``) that comes with slipswarm's sources
    (``bags/golden/``, refreshed by ``make golden``), wherever the test runs from; a
    :class:`SwarmBagError` in one line if there is none (an install without the sources)."""
    from bringup_scripts.report.golden import GOLDEN_DIR

    path = GOLDEN_DIR / name
    if not (path / "metadata.yaml").is_file():
        have = sorted(p.name for p in GOLDEN_DIR.glob("*") if (p / "metadata.yaml").is_file()) \
            if GOLDEN_DIR.is_dir() else []
        raise SwarmBagError(
            f"{path}: no golden bag {name!r} " + (f"(there are: {', '.join(have)})" if have else
                                                  "(the golden bags come with the source tree: "
                                                  "install it with pip install -e)"))
    return path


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

    def _fixture_domain(config: Any) -> int | None:
        """The exported domain, as the controller saw it under pytest-xdist."""
        worker_input = getattr(config, "workerinput", None)
        if worker_input is not None and _WORKER_INPUT_KEY in worker_input:
            return exported_domain(worker_input[_WORKER_INPUT_KEY])
        return exported_domain(_EXPORTED_DOMAIN)

    def _starter(out_dir: Callable[[], Path], config: Any) -> Callable[..., SwarmBag]:
        count = itertools.count()
        domain = _fixture_domain(config)

        def start(topology: str | Path, duration: float = 20.0, **kwargs: Any) -> SwarmBag:
            if domain is not None:
                kwargs.setdefault("domain_id", domain)
            return run_swarm(topology, out_dir(), duration, name=f"run{next(count)}", **kwargs)

        return start

    @pytest.fixture
    def swarm_run(tmp_path: Path, pytestconfig: Any) -> Iterator[Callable[..., SwarmBag]]:
        """``swarm_run(topology, duration=20, *, lockstep=True, extra=(), expect_dropout=False,
        timeout_s=900, domain_id=None)`` -> :class:`SwarmBag` (bags ``run0``, ``run1``, ... in
        ``tmp_path``). The domain: ``domain_id``, else an exported ``ROS_DOMAIN_ID``, else the
        next of this test process's block."""
        yield _starter(lambda: tmp_path, pytestconfig)

    @pytest.fixture(scope="module")
    def module_swarm_run(tmp_path_factory: Any, request: Any,
                         pytestconfig: Any) -> Iterator[Callable[..., SwarmBag]]:
        """``swarm_run`` for fixtures of a whole test file (``@pytest.fixture(scope="module")``):
        one run judged by many tests. Its bags are in a directory of the module's own."""
        made: list[Path] = []

        def out_dir() -> Path:
            if not made:
                made.append(tmp_path_factory.mktemp(request.module.__name__.rpartition(".")[2]))
            return made[0]

        yield _starter(out_dir, pytestconfig)

    @pytest.hookimpl(optionalhook=True)
    def pytest_configure_node(node: Any) -> None:
        """pytest-xdist: the workers take the ROS_DOMAIN_ID the controller was started with."""
        node.workerinput[_WORKER_INPUT_KEY] = _EXPORTED_DOMAIN

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_makereport(item: Any, call: Any) -> Any:
        """A :class:`SwarmBagError` (and a one-line :class:`SwarmRunError`) is its test's
        failure in one line, ``file:line: SwarmBagError: message``, at the test's own line:
        the traceback through this plugin says nothing the message does not."""
        report = yield
        excinfo = call.excinfo
        if (report.failed and excinfo is not None
                and isinstance(excinfo.value, (SwarmBagError, SwarmRunError))
                and "\n" not in str(excinfo.value)):
            report.longrepr = one_line_failure(excinfo, Path(str(item.path)))
        return report


def one_line_failure(excinfo: Any, test_file: Path) -> str:
    """``path:line: Kind: message`` at the deepest frame of ``test_file`` in the traceback (the
    test's line that asked), or at the raise when the test file is not in it."""
    entries = list(excinfo.traceback)
    ours = [e for e in entries if Path(str(e.path)) == test_file] or entries[-1:]
    where = ""
    if ours:
        entry = ours[-1]
        path = Path(str(entry.path))
        try:
            path = path.relative_to(Path.cwd())
        except ValueError:
            pass
        where = f"{path}:{entry.lineno + 1}: "
    return f"{where}{type(excinfo.value).__name__}: {excinfo.value}"
