"""Issue 26 item 2: one publisher per input topic. An unexpected publisher on a robot's input is
seen in the graph within a second, said on stderr and as an ERROR on /diagnostics naming the topic
and the intruding node, and holds the robot in its safe mode until the intruder is gone; the
intruder is a process of its own (tests/tools/intruder.py), written as anyone's would be."""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import topology_file
from bringup_scripts.bringup.intruders import INTRUDER_STATUS, watched_inputs, what_it_does
from bringup_scripts.report.metrics import degradations
from bringup_scripts.testing import SwarmBag
from swarm_ros import dds
from swarm_ros.intruders import UNNAMED_POLLS, PublisherWatch, Writer

INTRUDER = REPO / "tests" / "tools" / "intruder.py"


def _stamp(message: object) -> float:
    stamp = message.message.header.stamp  # type: ignore[attr-defined]
    return stamp.sec + stamp.nanosec * 1e-9


def _run_with_intruder(tmp_path: Path, domain_id: int, name: str, duration_s: float,
                       intruder_args: tuple[str, ...], after_s: float) -> list[str]:
    """A lockstep triangle paced at twice real time; ``after_s`` of wall time after its clock
    starts, tests/tools/intruder.py with ``intruder_args``; the run's stderr lines."""
    env = dds.environment(domain_id)
    run = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
         "--speed", "2", "--duration", str(duration_s), "--out", str(tmp_path), "--name", name],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(run.stderr or []), daemon=True)
    reader.start()
    intruder = None
    try:
        deadline = time.monotonic() + 120
        while not any("t =" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)  # the first progress line: the clock runs
        time.sleep(after_s)
        intruder = subprocess.Popen([sys.executable, str(INTRUDER), *intruder_args], env=env,
                                    stdout=subprocess.PIPE, text=True)
        assert intruder.wait(30) == 0
        assert run.wait(180) == 0, "".join(lines)
    finally:
        for proc in (run, intruder):
            if proc is not None and proc.poll() is None:
                proc.kill()
    reader.join(5)
    return lines


def test_the_writer_seen_alone_owns_a_topic_and_any_other_is_an_intruder() -> None:
    watch = PublisherWatch(["/f2/cmd_vel"])
    own, evil = Writer("/f2/follower_node", "aa"), Writer("/intruder", "bb")
    # two writers before one was ever alone (a killed process's lingering writer, say): no owner
    # to tell an intruder from, nothing said
    assert watch.update("/f2/cmd_vel", [Writer("/ghost", "ee"), own]) is None
    assert not watch.intruded
    assert watch.update("/f2/cmd_vel", [own]) is None  # its owner: nothing to say
    change = watch.update("/f2/cmd_vel", [own, evil])
    assert change is not None and change.intruders == ("/intruder",)
    assert "node /intruder" in change.describe() and watch.intruded
    assert watch.update("/f2/cmd_vel", [evil, own]) is None  # the order of the graph's answer
    # a writer the graph cannot name yet is waited for (its name comes a few polls later
    # under load), then said as it is
    unnamed = Writer("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_", "dd")
    for _ in range(UNNAMED_POLLS):
        assert watch.update("/f2/cmd_vel", [own, evil, unnamed]) is None
    later = watch.update("/f2/cmd_vel", [own, evil, unnamed])
    assert later is not None and len(later.intruders) == 2
    gone = watch.update("/f2/cmd_vel", [own])
    assert gone is not None and gone.intruders == () and not watch.intruded
    # the owner restarts (a respawned robot) while its killed process's writer lingers in the
    # graph: a writer under the owner's node name is not an intruder
    assert watch.update("/f2/cmd_vel", [own, Writer("/f2/follower_node", "cc")]) is None
    assert watch.update("/f2/cmd_vel", []) is None
    assert watch.update("/f2/cmd_vel", [Writer("/f2/follower_node", "cc")]) is None
    again = watch.update("/f2/cmd_vel", [Writer("/f2/follower_node", "cc"), evil])
    assert again is not None and again.intruders == ("/intruder",)


def test_every_input_of_the_triangle_is_watched_with_the_robots_it_holds() -> None:
    inputs = watched_inputs(topology_file.load("triangle.yaml"))
    assert inputs["/f2/cmd_vel"] == ("f2",)
    assert inputs["/leader/odom"] == ("leader", "f1")  # f1's observer is pinned to it
    assert inputs["/f1/leader_estimate"] == ("f1", "f2")  # its follower and f2, who hears f1
    assert inputs["/leader/reference"] == ("leader",)
    assert inputs["/clock"] == ("leader", "f1", "f2", "f3")


def test_what_the_supervisor_says_each_intrusion_does_is_what_the_nodes_do() -> None:
    inputs = watched_inputs(topology_file.load("triangle.yaml"))
    assert what_it_does("/f2/cmd_vel", inputs["/f2/cmd_vel"]) == "holding f2 still until it is gone"
    assert what_it_does("/f1/leader_estimate", inputs["/f1/leader_estimate"]) == (
        "holding f1 still, and out of the sums of f2's observer, until it is gone")
    assert what_it_does("/clock", inputs["/clock"]) == "every robot refuses its ticks that go back"


@pytest.mark.graph
def test_an_intruder_on_a_plants_commands_is_named_and_the_robot_holds_still(
        tmp_path: Path, domain_id: int) -> None:
    """A lockstep triangle paced at twice real time; a second process publishes on
    /f2/cmd_vel for 5 s of wall time (v = 1.4 m/s), then exits."""
    lines = _run_with_intruder(tmp_path, domain_id, "intruded", 30.0,
                               ("/f2/cmd_vel", "cmd_vel", "5"), 1.0)
    said = [line.strip() for line in lines if line.startswith(("swarm: error: /f2/cmd_vel",
                                                                "swarm: /f2/cmd_vel"))]
    assert len(said) == 2, "".join(lines)
    assert said[0] == ("swarm: error: /f2/cmd_vel has an unexpected publisher: node /intruder "
                       "(holding f2 still until it is gone)"), said
    assert said[1] == "swarm: /f2/cmd_vel: the unexpected publisher is gone: f2 back", said
    bag = tmp_path / "intruded"
    entries = [d for d in degradations(bag) if d["name"] == INTRUDER_STATUS]
    assert len(entries) == 1 and entries[0]["topic"] == "/f2/cmd_vel"
    assert entries[0]["intruders"] == "/intruder" and entries[0]["robot"] == "f2"
    began = entries[0]["t_s"]
    ended = next(_stamp(d) for d in read_messages(bag, ["/diagnostics"])
                 for s in d.message.status if s.name == INTRUDER_STATUS and s.level == 0)
    odom = SwarmBag(bag).series["/f2/odom"]  # t, x, y, theta, v, omega
    # the plant sees the graph from its own process (its discovery may lag the supervisor's by
    # a second or two under load): it stood still, obeying no one, for a stretch of the intrusion
    during = odom[(odom[:, 0] >= began) & (odom[:, 0] <= ended)]
    still = np.abs(during[:, 4]) < 1e-12
    longest = max((len(run) for run in np.split(still, np.flatnonzero(np.diff(still)) + 1)
                   if run.size and run[0]), default=0)
    assert longest * 0.02 >= 3.0, (longest, ended - began)
    later = odom[odom[:, 0] > ended + 1.5]
    assert len(later) > 50 and np.max(np.abs(later[:, 4])) > 0.05  # and moves again after


def test_a_clock_that_goes_back_is_refused_and_a_restart_taken() -> None:
    """Issue 26 item 4 (swarm_ros.ticks.ClockGuard): ticks older than the last one taken are
    refused, each said and counted; ticks of an intruder at t = 0 interleaved with the real
    clock never pass; a clock that goes back and runs on alone for a second is a restart."""
    from swarm_ros.ticks import ClockGuard

    guard = ClockGuard()
    ms = 1_000_000
    for t in range(0, 5000, 20):  # the real clock, up to 5 s
        assert guard.take(t * ms) is None and guard.taken
    said = guard.take(0)
    assert not guard.taken and said == "refusing a /clock tick that goes back, from 4.980 s to 0.000 s"
    for k in range(200):  # the intruder's t = 0, 0.02, ... between the real ticks
        guard.take((5000 + 20 * k) * ms)
        assert guard.taken
        guard.take(20 * k * ms)
        assert not guard.taken
    assert guard.refused == 201
    restarted = ClockGuard()
    restarted.take(30_000 * ms)
    texts = [restarted.take(t * ms) for t in range(0, 1100, 20)]  # a replay starting over, alone
    taken_at = next(k for k, text in enumerate(texts) if text and "restart" in text)
    assert taken_at * 20 == 1000 and all(text is None for text in texts[taken_at + 1:])
    assert restarted.last_ns == 1080 * ms and restarted.taken


@pytest.mark.graph
def test_after_a_backwards_clock_nothing_valid_is_dropped(tmp_path: Path, domain_id: int) -> None:
    """An intruder publishes /clock ticks from t = 0 beside a lockstep run's clock for 4 s:
    every one is refused and said, nothing valid is dropped as 'ahead of the clock' after them,
    and the formation holds (from the bag)."""
    _run_with_intruder(tmp_path, domain_id, "clocked", 24.0, ("/clock", "clock", "4"), 2.0)
    from bringup_scripts.report.metrics import compute

    m = compute(tmp_path / "clocked")
    texts = [w["message"] for w in m["warnings"]]
    assert any("refusing a /clock tick that goes back" in t for t in texts), texts
    assert not any("ahead of the clock" in t for t in texts), texts
    assert any(d["name"] == INTRUDER_STATUS and d["topic"] == "/clock" for d in m["degraded"])
    assert m["formation_rmse_after_10s_m"] < 0.02, m["formation_rmse_after_10s_m"]
