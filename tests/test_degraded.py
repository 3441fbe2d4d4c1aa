"""Loud degradation: a robot that lockstep stops waiting for is said, kept in the bag, and reported.

The leader's controller is stopped (SIGSTOP) in the middle of a lockstep run until the supervisor
gives it up, then continued: the run goes on without it, and the give-up is on stderr even with
``--quiet``, on ``/diagnostics`` in the bag, in ``swarm report`` (text and JSON), and fails the
test helpers unless the test expected a dropout.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, children, swarm

from bringup_scripts.bags.reader import bag_topics, read_messages
from bringup_scripts.bringup import supervisor as run_module
from bringup_scripts.report.metrics import compute
from bringup_scripts.testing import SwarmBag, SwarmRunError, check_give_ups
from swarm_ros import dds, topics


def _command_lines(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of each child process of ``pid``."""
    found = []
    for child in children(pid):
        try:
            found.append((child, Path(f"/proc/{child}/cmdline").read_text().replace("\0", " ")))
        except OSError:  # it just ended
            continue
    return found


def _wait_for_clock(domain: int, at_least_s: float, timeout_s: float) -> None:
    """Until the run's /clock reaches ``at_least_s`` (bounded)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    dds.configure(domain)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("clock_probe", context=context)
    now = [0.0]
    node.create_subscription(Clock, topics.CLOCK, lambda m: now.__setitem__(
        0, m.clock.sec + m.clock.nanosec * 1e-9), 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while now[0] < at_least_s:
            assert time.monotonic() < deadline, f"the clock never reached {at_least_s} s"
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.graph
def test_a_robot_given_up_in_lockstep_is_said_recorded_and_reported(tmp_path: Path,
                                                                    domain_id: int) -> None:
    err_path = tmp_path / "stderr.txt"
    with err_path.open("w") as err_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "bringup_scripts.cli", "run", "leader.yaml", "--duration", "600",
             "--lockstep", "--process-per-node", "--quiet", "--json",
             "--out", str(tmp_path), "--name", "stopped"],
            env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE, stderr=err_file,
            text=True)

    def said_so() -> bool:
        return "no longer waited for" in err_path.read_text()

    try:
        _wait_for_clock(domain_id, 2.0, timeout_s=90)
        controller = [pid for pid, cmd in _command_lines(proc.pid) if "--node-index 2" in cmd]
        assert len(controller) == 1, _command_lines(proc.pid)
        os.kill(controller[0], signal.SIGSTOP)  # the clock waits for it, then gives it up
        try:
            deadline = time.monotonic() + run_module.LOCKSTEP_TIMEOUT_S + 30.0
            while not said_so():
                assert time.monotonic() < deadline and proc.poll() is None, "never given up"
                time.sleep(0.05)
        finally:
            os.kill(controller[0], signal.SIGCONT)
        proc.send_signal(signal.SIGINT)  # the run has shown what it does: end it
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = err_path.read_text()
    lines = err.splitlines()
    assert proc.returncode == 130, err
    said = [ln for ln in lines if ln.startswith("swarm: /") and "no longer waited for" in ln]
    assert said and "/leader/slip_estimate did not answer" in said[0], err  # despite --quiet
    metrics = json.loads(out)
    give_ups = metrics["lockstep_give_ups"]
    # once at least (a continued controller can fall behind again while it catches up)
    assert give_ups and {g["topic"] for g in give_ups} == {"/leader/slip_estimate"}, give_ups
    assert len(said) == len(give_ups)
    assert all(g["t_s"] >= 2.0 for g in give_ups)
    bag = tmp_path / "stopped"
    assert bag_topics(bag)[topics.DIAGNOSTICS] == topics.DIAGNOSTICS_TYPE
    # beside the robots' live health (swarm_ros/diagnostics.py), one WARN array a give-up
    said_in_bag = [s for m in read_messages(bag, [topics.DIAGNOSTICS]) for s in m.message.status
                   if s.name == topics.LOCKSTEP_STATUS]
    assert len(said_in_bag) == len(give_ups) and {s.level for s in said_in_bag} == {1}
    assert "the run degraded" in err
    report = swarm("report", str(bag), domain=domain_id)
    assert report.returncode == 0, report.stderr
    assert "degraded at t = " in report.stdout and "/leader/slip_estimate" in report.stdout
    # the test helpers refuse such a run unless the test asked for a dropout
    judged = SwarmBag(bag)
    judged.__dict__["metrics"] = metrics
    with pytest.raises(SwarmRunError, match="give-up"):
        check_give_ups(judged, expect_dropout=False)
    check_give_ups(judged, expect_dropout=True)


def test_a_bag_without_diagnostics_reports_no_degradation() -> None:
    golden = REPO / "bags" / "golden" / "triangle"
    metrics = compute(golden)
    assert metrics["degraded"] == [] and metrics["lockstep_give_ups"] == []
