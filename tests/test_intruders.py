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

from bringup_scripts.bringup import topology_file
from bringup_scripts.bringup.intruders import INTRUDER_STATUS, watched_inputs
from bringup_scripts.report.metrics import degradations
from bringup_scripts.testing import SwarmBag
from swarm_ros import dds
from swarm_ros.intruders import PublisherWatch, Writer

INTRUDER = REPO / "tests" / "tools" / "intruder.py"


def test_the_writer_seen_alone_owns_a_topic_and_any_other_is_an_intruder() -> None:
    watch = PublisherWatch(["/f2/cmd_vel"])
    own, evil = Writer("/f2/follower_node", "aa"), Writer("/intruder", "bb")
    assert watch.update("/f2/cmd_vel", [own]) is None  # its owner: nothing to say
    change = watch.update("/f2/cmd_vel", [own, evil])
    assert change is not None and change.intruders == ("/intruder",)
    assert "node /intruder" in change.describe() and watch.intruded
    assert watch.update("/f2/cmd_vel", [evil, own]) is None  # the order of the graph's answer
    gone = watch.update("/f2/cmd_vel", [own])
    assert gone is not None and gone.intruders == () and not watch.intruded
    # the owner restarts (a respawned robot): the writer alone is the owner again
    assert watch.update("/f2/cmd_vel", []) is None
    assert watch.update("/f2/cmd_vel", [Writer("/f2/follower_node", "cc")]) is None
    again = watch.update("/f2/cmd_vel", [Writer("/f2/follower_node", "cc"), own])
    assert again is not None and again.intruders == ("/f2/follower_node",)  # by GID, not name


def test_every_input_of_the_triangle_is_watched_with_the_robots_it_holds() -> None:
    inputs = watched_inputs(topology_file.load("triangle.yaml"))
    assert inputs["/f2/cmd_vel"] == ("f2",)
    assert inputs["/leader/odom"] == ("leader", "f1")  # f1's observer is pinned to it
    assert inputs["/f1/leader_estimate"] == ("f1", "f2")  # its follower and f2, who hears f1
    assert inputs["/leader/reference"] == ("leader",)
    assert inputs["/clock"] == ("leader", "f1", "f2", "f3")


@pytest.mark.graph
def test_an_intruder_on_a_plants_commands_is_named_and_the_robot_holds_still(
        tmp_path: Path, domain_id: int) -> None:
    """A lockstep triangle paced at twice real time; a second process publishes on
    /f2/cmd_vel for 3 s of wall time (v = 1.4 m/s), then exits."""
    env = dds.environment(domain_id)
    run = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
         "--speed", "2", "--duration", "24", "--out", str(tmp_path), "--name", "intruded"],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(run.stderr or []), daemon=True)
    reader.start()
    intruder = None
    try:
        deadline = time.monotonic() + 120
        while not any("t =" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)  # the first progress line: the clock runs
        time.sleep(1.0)  # f2 near its slot by now
        intruder = subprocess.Popen([sys.executable, str(INTRUDER), "/f2/cmd_vel", "cmd_vel", "3"],
                                    env=env, stdout=subprocess.PIPE, text=True)
        assert intruder.wait(30) == 0
        assert run.wait(180) == 0, "".join(lines)
    finally:
        for proc in (run, intruder):
            if proc is not None and proc.poll() is None:
                proc.kill()
    reader.join(5)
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
    odom = SwarmBag(bag).series["/f2/odom"]  # t, x, y, theta, v, omega
    # the plant polls the graph on its own, every 0.5 s of wall time (1 s of this run's time)
    held = odom[(odom[:, 0] > began + 1.5) & (odom[:, 0] < began + 4.0)]
    assert len(held) > 50 and np.max(np.abs(held[:, 4])) < 1e-9  # the plant obeyed no one
    later = odom[odom[:, 0] > began + 8.0]
    assert len(later) > 50 and np.max(np.abs(later[:, 4])) > 0.05  # and moves again after
