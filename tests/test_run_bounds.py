"""The supervisor never waits for ever: a restarted host that does not come up is killed after
READY_TIMEOUT_S (its stacks in its log), and a lockstep run that stops ticking says where.

These drive the supervisor's own bookkeeping with a real hung process, without a ROS graph.
"""
from __future__ import annotations

import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from bringup_scripts.bringup import supervisor as supervisor_module
from bringup_scripts.bringup import topology_file
from bringup_scripts.bringup.barrier import Barrier, has_estimate
from bringup_scripts.bringup.options import READY_TIMEOUT_S, RunOptions
from bringup_scripts.bringup.processes import Host
from bringup_scripts.testing import SwarmRunError, _run_bounded
from formation_core.observer import LeaderEstimate
from swarm_ros import cdr

# a process that hangs as a host could (its stacks on SIGUSR1, as bringup_scripts/bringup/host.py does)
HUNG = ("import faulthandler, signal, sys, time\n"
        "faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)\n"
        "print('up', flush=True)\n"
        "def participant_creation():\n"
        "    time.sleep(600)\n"
        "participant_creation()\n")


STEP_NS = 20_000_000


def _stamped(stamp_ns: int) -> bytes:
    """Raw CDR whose leading header stamp is ``stamp_ns`` (all that the barrier reads)."""
    return struct.pack("<4siI", b"\x00\x01\x00\x00", *divmod(stamp_ns, 1_000_000_000))


def _estimate(stamp_ns: int) -> LeaderEstimate:
    return LeaderEstimate(stamp_s=stamp_ns / 1e9, pose=(1.0, 2.0, 0.5), pose_rate=(0.1, 0.0, 0.0),
                          v=0.1, v_rate=0.0, omega=0.0, omega_rate=0.0)


def _supervisor(tmp_path: Path) -> supervisor_module._Supervisor:
    path = topology_file.resolve("triangle.yaml")
    options = RunOptions(out_dir=tmp_path, run_name="bounds", lockstep=True, quiet=True)
    return supervisor_module._Supervisor(topology_file.load(str(path)), path, 1.0, options)


def _hung_host(tmp_path: Path, name: str, age_s: float) -> Host:
    """A Host around a hung process, as if restarted ``age_s`` of wall time ago."""
    host = Host.__new__(Host)
    host.name, host.log_path = name, tmp_path / f"{name}.log"
    host.robots = [name.split("_")[1]]
    host._log = host.log_path.open("wb")
    host.proc = subprocess.Popen([sys.executable, "-c", HUNG], stdout=subprocess.PIPE,
                                 stderr=host._log)
    assert host.proc.stdout is not None and host.proc.stdout.readline() == b"up\n"
    host.ready, host.started_wall = threading.Event(), time.monotonic() - age_s
    return host


def test_a_restarted_host_that_never_comes_up_is_killed_with_its_stacks(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    supervisor = _supervisor(tmp_path)
    supervisor.options.quiet = False
    supervisor.clock = SimpleNamespace(step_ns=STEP_NS)
    supervisor.now_ns = 13 * STEP_NS
    late = _hung_host(tmp_path, "host_f2_controllers", READY_TIMEOUT_S + 1.0)
    fresh = _hung_host(tmp_path, "host_f3_controllers", 0.0)
    up = _hung_host(tmp_path, "host_f1_controllers", READY_TIMEOUT_S + 1.0)
    up.ready.set()
    try:
        supervisor._restarting = [late, fresh, up]
        supervisor._settle_restarts(time.monotonic())
        # the late one is gone, the fresh one is still waited for, the READY one no longer
        assert supervisor._restarting == [fresh]
        assert late.proc.wait(5.0) == -signal.SIGKILL
        assert fresh.proc.poll() is None and up.proc.poll() is None
        # the READY one is waited for at the next tick: its answer and its leader estimate
        assert supervisor.barrier.rejoining
        assert not supervisor.barrier.answered(14 * STEP_NS)
        late._log.close()
        log = late.log_path.read_text()
        assert "participant_creation" in log  # where it hung, from its own stacks
        said = capsys.readouterr().err
        assert "restarted host_f2_controllers did not come up within 30 s" in said
        assert str(late.log_path) in said
        # the lockstep clock is held for no one now that the fresh one is READY too
        fresh.ready.set()
        supervisor._settle_restarts(time.monotonic())
        assert supervisor._restarting == []
    finally:
        for host in (late, fresh, up):
            host.proc.kill()
            host.proc.wait()
            host._log.close()


def test_a_stalled_lockstep_run_names_what_it_waits_for(tmp_path: Path) -> None:
    supervisor = _supervisor(tmp_path)
    supervisor.now_ns = 2_500_000_000
    for robot in ("leader", "f1", "f3"):  # all but f2 answered t = 2.5 s
        topic = f"/{robot}/slip_estimate"
        supervisor.barrier._latest[topic] = supervisor.now_ns
    message = supervisor._stall_message(121.0)
    assert message.startswith("lockstep stalled at t = 2.50 s: no tick for 121 s")
    assert "/f2/slip_estimate" in message and "/f1/slip_estimate" not in message


def test_a_run_that_hangs_is_killed_and_says_where(tmp_path: Path) -> None:
    with pytest.raises(SwarmRunError) as raised:
        _run_bounded([sys.executable, "-c", HUNG], {}, timeout_s=1.0)
    text = str(raised.value)
    assert "did not end within 1 s" in text.splitlines()[0]
    assert "participant_creation" in text


def test_a_restart_keeps_what_the_robot_had_learned() -> None:
    """``--param`` reaches the node that declares it, also when the plan left it at its default
    (the restart of a killed robot passes its last slip estimate this way)."""
    from bringup_scripts.bringup import plan

    launches = plan.plan_nodes(topology_file.load("triangle.yaml"), {"f2"})
    assert all("initial_slip_estimate" not in dict(n.parameters) for n in launches)
    restored = plan.with_parameter(launches, "f2:initial_slip_estimate=1.551086")
    follower = next(n for n in restored if n.kind == "follower_node")
    assert dict(follower.parameters)["initial_slip_estimate"] == 1.551086
    observer = next(n for n in restored if n.kind == "observer_node")
    assert observer == next(n for n in launches if n.kind == "observer_node")
    for bad, why in (("f1:initial_slip_estimate=1.5", "no node of 'f1' here declares"),
                     ("f2:no_such_parameter=1", "no node of 'f2' here declares"),
                     ("f2:initial_slip_estimate=fast", "takes a float, not 'fast'"),
                     ("f2initial_slip_estimate", "expected ROBOT:NAME=VALUE")):
        with pytest.raises(ValueError, match=why):
            plan.with_parameter(launches, bad)


def test_lockstep_waits_for_a_restarted_robot_until_it_answers_in_full() -> None:
    """After a restart, the barrier waits for the robot's answer and its leader estimate from
    its first tick on (the loop lets a tick go after REJOIN_TICK_S without them); once both came
    in, only the answers are waited for, as before the kill."""
    answers = ["/leader/slip_estimate", "/f1/slip_estimate", "/f2/slip_estimate"]
    barrier = Barrier(answers)
    t = [k * STEP_NS for k in range(10)]
    for topic in answers:
        barrier.heard(topic, _stamped(t[1]))
    barrier.drop(["/f2/slip_estimate"])  # killed after t1
    for topic in answers[:2]:
        barrier.heard(topic, _stamped(t[2]))
    assert barrier.answered(t[2])

    estimate = "/f2/leader_estimate"
    barrier.rejoin("host_f2", ["/f2/slip_estimate", estimate], t[3], 100.0,
                   {estimate: has_estimate})
    assert barrier.answered(t[2])  # not waited for before its first tick
    for topic in answers[:2]:
        barrier.heard(topic, _stamped(t[3]))
    assert not barrier.answered(t[3])  # waited for from it on
    assert barrier.answered(t[3], rejoining=False)  # ... which the loop may give up on a tick
    assert barrier.waiting(t[3]) == ["/f2/slip_estimate", "/f2/leader_estimate"]
    assert barrier.give_up(t[3]) == []  # not the 2 s give-up: its own time limit
    barrier.heard("/f2/slip_estimate", _stamped(t[3]))
    # "no estimate at this tick" (its neighbours' writers do not reach it yet) does not count
    assert barrier.heard(estimate, cdr.encode_no_estimate(t[3], "odom"))
    assert not barrier.answered(t[3]) and barrier.rejoined(50.0) == []
    barrier.heard(estimate, cdr.encode_leader_estimate(_estimate(t[3]), "odom"))
    assert barrier.answered(t[3])
    assert barrier.rejoined(50.0) == ["host_f2 answers in full again at t = 0.06 s"]
    assert not barrier.rejoining
    # from now on its leader estimate is not an answer, its slip estimate is, as before
    assert not barrier.heard("/f2/leader_estimate", _stamped(t[4]))
    for topic in answers[:2]:
        barrier.heard(topic, _stamped(t[4]))
    assert not barrier.answered(t[4])
    barrier.heard("/f2/slip_estimate", _stamped(t[4]))
    assert barrier.answered(t[4])


def test_a_restarted_robot_that_never_answers_in_full_is_no_longer_waited_for() -> None:
    barrier = Barrier(["/leader/slip_estimate", "/f2/slip_estimate"])
    barrier.rejoin("host_f2", ["/f2/slip_estimate", "/f2/leader_estimate"], STEP_NS, 10.0)
    barrier.heard("/leader/slip_estimate", _stamped(STEP_NS))
    barrier.heard("/f2/slip_estimate", _stamped(STEP_NS))  # but never a leader estimate
    assert barrier.rejoined(9.0) == []  # still in time
    said = barrier.rejoined(10.5)
    assert said == ["host_f2 came up, but /f2/leader_estimate did not answer within 30 s: "
                    "the clock no longer waits for it"]
    assert barrier.answered(STEP_NS) and not barrier.rejoining


def test_a_host_given_malformed_reader_counts_fails_in_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "bringup_scripts.bringup.host", "triangle.yaml",
                           "--expect-readers", "[1, 2"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --expect-readers '[1, 2': expected a JSON object of counts"]


WATCHED = ("import sys, time\n"
           "from pathlib import Path\n"
           "from bringup_scripts.bringup import processes\n"
           "processes.TEARDOWN_TIMEOUT_S = 0.5\n"
           "watchdog = processes.TeardownWatchdog(Path(sys.argv[1]))\n"
           "watchdog.bag_closed = True\n"
           "def destroy_node():\n"
           "    time.sleep(float(sys.argv[2]))\n"
           "destroy_node()\n"
           "watchdog.cancel()\n")


def test_a_hung_shutdown_ends_in_one_line_with_its_stacks(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", WATCHED, str(tmp_path / "bag"), "30"],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 3
    stacks = tmp_path / "bag.logs" / "supervisor.stacks.txt"
    assert proc.stderr.strip().splitlines() == [
        f"swarm: error: shutting down took more than 0.5 s (the bag is closed; stacks in "
        f"{stacks}): exiting"]
    assert "destroy_node" in stacks.read_text()


def test_a_hang_the_watchdog_cannot_end_says_where_on_stderr(tmp_path: Path) -> None:
    """A hang that holds the GIL leaves the watchdog's timer no turn (here: the timer does
    nothing); the backstop 5 s later exits 1, its stacks on stderr, not in a file nobody reads."""
    silent_timer = WATCHED.replace("watchdog = processes.TeardownWatchdog",
                                   "processes.TeardownWatchdog._fire = lambda self: None\n"
                                   "watchdog = processes.TeardownWatchdog")
    proc = subprocess.run([sys.executable, "-c", silent_timer, str(tmp_path / "bag"), "30"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert proc.stderr.startswith("Timeout (") and "destroy_node" in proc.stderr, proc.stderr


def test_a_shutdown_in_time_leaves_nothing_behind(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", WATCHED, str(tmp_path / "bag"), "0"],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 0 and proc.stderr == ""
    assert list((tmp_path / "bag.logs").iterdir()) == []


def test_the_listeners_of_a_killed_robot_are_excused_one_tick() -> None:
    """f3 hears only f2: after f2 is killed, f3's observer waits at the next tick for the
    estimate f2 would have sent, so lockstep does not wait for f3 at that tick (and only then)."""
    barrier = Barrier(["/f2/slip_estimate", "/f3/slip_estimate"])
    for topic in ("/f2/slip_estimate", "/f3/slip_estimate"):
        barrier.heard(topic, _stamped(STEP_NS))
    barrier.drop(["/f2/slip_estimate"])
    barrier.excuse(["/f3/slip_estimate", "/not/an/answer"], 3 * STEP_NS)
    assert not barrier.answered(2 * STEP_NS)  # f3 answers the kill's own tick as usual
    barrier.heard("/f3/slip_estimate", _stamped(2 * STEP_NS))
    assert barrier.answered(2 * STEP_NS)
    assert barrier.answered(3 * STEP_NS)  # excused at the tick after
    assert not barrier.answered(4 * STEP_NS)  # and waited for again
    barrier.heard("/f3/slip_estimate", _stamped(4 * STEP_NS))
    assert barrier.answered(4 * STEP_NS)
