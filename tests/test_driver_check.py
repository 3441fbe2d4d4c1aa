"""``swarm driver-check``: live drivers judged against docs/drivers.md.

The judges are pure and tested on made-up recordings; then the whole command runs against
``sim_robot``, the stand-in driver of tests/tools/standin_driver.py and the drivers of
tests/tools/broken_drivers.py (a user's driver, one fault each), each kind failing exactly the
check its fault breaks.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml
from conftest import REPO

from bringup_scripts.bringup import driver_check as dc
from bringup_scripts.testing import next_domain
from bringup_scripts.cli import main
from swarm_ros import dds

TOOLS = REPO / "tests" / "tools"
TARGET = dc.DriverTarget("r", "/r/odom", "/r/cmd_vel", "geometry_msgs/msg/Twist", 50.0)


def _samples(n: int = 50, period: float = 0.02, *, stamp0: float = 100.0, clock_lag: float = 0.0,
             frame: str = "world", child: str = "r/base_link", wall0: float = 100.0,
             motion=lambda t: (0.0, 0.0, 0.0, 0.0, 0.0)) -> list[dc.Sample]:
    """Odometry at ``period``; ``motion(t)`` -> (x, y, yaw, v, omega) at wall time t."""
    out = []
    for k in range(n):
        stamp, wall = stamp0 + k * period, wall0 + k * period
        x, y, yaw, v, omega = motion(wall)
        out.append(dc.Sample(wall, stamp + clock_lag, stamp + 1.8e9, stamp, frame, child, x, y,
                             yaw, v, omega))
    return out


def _recording(samples: list[dc.Sample], **kwargs) -> dc.Recording:
    rec = dc.Recording(TARGET, samples=samples, **kwargs)
    rec.stream = (samples[0].wall_s, samples[-1].wall_s)
    return rec


# -- the judges, on made-up recordings -------------------------------------------------------


def test_rate_and_jitter_judge_the_stamps() -> None:
    assert dc.judge_rate(_samples(), 50.0).ok
    slow = dc.judge_rate(_samples(period=0.05), 50.0)
    assert slow.ok is False and "20.0 Hz" in slow.detail and "at least 40 Hz" in slow.detail
    assert dc.judge_jitter(_samples(), 50.0).ok
    # bursts: three messages 2 ms apart every 60 ms (50 Hz on average)
    bursty = [replace(s, stamp_s=100.0 + 0.06 * (k // 3) + 0.002 * (k % 3))
              for k, s in enumerate(_samples(60))]
    assert dc.judge_rate(bursty, 50.0).ok
    assert dc.judge_jitter(bursty, 50.0).ok is False
    missed = [s for k, s in enumerate(_samples()) if k % 7 != 3]  # a tick missed now and then
    assert dc.judge_jitter(missed, 50.0).ok
    gap = [s for k, s in enumerate(_samples()) if not 20 <= k < 26]  # 140 ms without odometry
    assert dc.judge_jitter(gap, 50.0).ok is False


def test_the_clock_of_the_stamps_is_named() -> None:
    on_clock = dc.judge_clock(_samples(clock_lag=0.02), "sim")
    assert on_clock.ok and "swarm's /clock" in on_clock.detail
    # a driver on use_sim_time:=false: its stamps are the system clock's, /clock is at 3 s
    system = [replace(s, clock_s=3.0, system_s=s.stamp_s + 0.01) for s in _samples(stamp0=1.8e9)]
    wrong = dc.judge_clock(system, "sim")
    assert wrong.ok is False and "system clock" in wrong.detail and "use_sim_time:=true" in wrong.detail
    assert dc.judge_clock(system, "system").ok
    neither = dc.judge_clock(_samples(clock_lag=-7.0), "sim")
    assert neither.ok is False and "neither" in neither.detail
    assert dc.judge_clock(_samples(), "sim", ["/sim_clock", "/sim_clock"]).ok is False


def test_frames_must_be_world_and_a_base_frame() -> None:
    assert dc.judge_frames(_samples(), TARGET).ok
    bad = [replace(s, problems=(("frame", "/r/odom has frame_id 'r/odom'"),)) for s in _samples()]
    check = dc.judge_frames(bad, TARGET)
    assert check.ok is False and "frame_id 'r/odom'" in check.detail
    assert dc.judge_frames(_samples(child=""), TARGET).ok is False


def _turning(stop_after: float | None):
    """A robot turned from wall 101 to 102 (commands), stopping ``stop_after`` s later."""
    def motion(t: float):
        end = 102.0 + (math.inf if stop_after is None else stop_after)
        omega = 0.2 if 101.0 <= t <= end else 0.0
        yaw = 0.2 * (min(max(t, 101.0), end) - 101.0)
        return 0.0, 0.0, yaw, 0.0, omega
    return motion


def test_the_watchdog_must_stop_the_robot() -> None:
    ok = _recording(_samples(200, motion=_turning(0.5)), turn=(101.0, 102.0))
    assert dc.judge_watchdog(ok).ok, dc.judge_watchdog(ok)
    never = _recording(_samples(200, motion=_turning(None)), turn=(101.0, 102.0))
    check = dc.judge_watchdog(never)
    assert check.ok is False and "still moving" in check.detail
    deaf = _recording(_samples(200), turn=(101.0, 102.0))
    assert "did not turn" in dc.judge_watchdog(deaf).detail
    assert dc.judge_watchdog(_recording(_samples())).ok is None


def _driving(speed: float, pose_factor: float, twist: bool = True):
    """Commands 0.1 m/s from wall 101 to 103; the robot goes ``speed``, its pose reports
    ``pose_factor`` of that, its twist ``speed`` (or nothing)."""
    def motion(t: float):
        x = speed * (min(max(t, 101.0), 103.0) - 101.0) * pose_factor
        return x, 0.0, 0.0, speed if twist and 101.0 < t <= 103.0 else 0.0, 0.0
    return motion


@pytest.mark.parametrize(("speed", "pose_factor", "ok", "said"), [
    (0.067, 1.0, True, "sees the robot's real motion"),
    (0.1, 1.0, False, "encoder odometry"),
    (0.08, 0.0, False, "twist-only odometry"),
    (0.08, 1.25, False, "different sources"),
    (0.0, 1.0, False, "did not move"),
])
def test_the_motion_tells_a_real_pose_from_encoder_odometry(speed: float, pose_factor: float,
                                                            ok: bool, said: str) -> None:
    rec = _recording(_samples(250, motion=_driving(speed, pose_factor)), move=(101.0, 103.0, 2.0))
    check = dc.judge_motion(rec)
    assert check.ok is ok and said in check.detail, check
    if said == "encoder odometry":
        assert dc.judge_motion(rec, slip_free=True).ok


def test_a_motion_not_made_says_why() -> None:
    deaf = _recording(_samples())  # its command input has another type: nothing was sent
    assert dc.judge_motion(deaf).detail == "no command input of the swarm's type to command"
    assert dc.judge_watchdog(deaf).detail == "no command input of the swarm's type to command"
    quiet = _recording(_samples(), commandable=True)
    assert dc.judge_motion(quiet).detail.startswith("not asked (--move drives the robot 15 cm")
    assert dc.judge_watchdog(quiet).detail == "not commanded (--no-motion)"
    late = _recording(_samples(), commandable=True, cut_short="cut short by the 15 s budget")
    assert dc.judge_motion(late).detail == "cut short by the 15 s budget"


def test_tf_is_optional_but_must_agree_with_the_odometry() -> None:
    rec = _recording(_samples(motion=lambda t: (1.0, 2.0, 0.5, 0.0, 0.0)))
    assert "no TF" in dc.judge_tf(rec).detail and dc.judge_tf(rec).ok
    rec.standing_transforms = {"r/odom": dc.Transform("world", "r/odom", 1.0, 0.0, 0.5),
                               "r/base_link": dc.Transform("r/odom", "r/base_link",
                                                           2.0 * math.sin(0.5), 2.0 * math.cos(0.5), 0.0)}
    assert dc.judge_tf(rec).ok, dc.judge_tf(rec)
    rec.standing_transforms["r/odom"] = dc.Transform("world", "r/odom", 1.3, 0.0, 0.5)
    check = dc.judge_tf(rec)
    assert check.ok is False and "0.300 m" in check.detail


@pytest.mark.parametrize(("args", "said"), [
    ([], "name the robot(s) to check"),
    (["f1", "f9", "--topology", "triangle.yaml"], "robot 'f9' is not in triangle.yaml"),
    (["--topology", "triangle.yaml"], "no robot has driver: external"),
    (["f2", "--odom", "bad topic"], "--odom 'bad topic': must be a ROS topic name"),
    (["f2", "f3", "--cmd-vel", "x"], "give one ROBOT"),
    (["2f"], "robot '2f': must be a name"),
])
def test_bad_input_is_one_line_before_any_dds(args: list[str], said: str, capsys) -> None:
    assert main(["driver-check", *args]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1, err


# -- live drivers ------------------------------------------------------------------------------

BROKEN = {  # fault -> the one check it fails
    "wrong_type": "odometry", "stamped_cmd": "commands", "best_effort": "odometry_qos",
    "wrong_frame": "frames", "other_clock": "clock", "no_watchdog": "watchdog",
    "twist_only": "motion", "encoder_odom": "motion", "slow": "rate",
}


def _start(args: list[str], domain: int) -> subprocess.Popen:
    return subprocess.Popen(args, env=dds.environment(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _await_up(procs: list[subprocess.Popen], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    for proc in procs:
        line = ""
        while "DRIVER UP" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        assert "DRIVER UP" in line, proc.stderr.read() if proc.poll() is not None else "no DRIVER UP"


def _stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _check(args: list[str], domain: int) -> subprocess.Popen:
    return _start([sys.executable, "-m", "bringup_scripts.cli", "driver-check", *args, "--json"],
                  domain)


GOOD = ["sim", "user", "standin"]
# the swarm's rate of these checks: 20 Hz rather than 50 keeps the fifteen processes light on
# the shared machines (a loaded machine slows the clock, and the commanded phases with it)
RATE = "20"
LOAD_SENSITIVE = {"rate", "jitter"}  # how often a driver's timer fires: the machine's load says
DYNAMIC = {"watchdog", "motion"}  # the commanded phases, which a very slow clock cuts short


def _live_check(tmp_path: Path, domains: tuple[int, int, int]) -> dict[str, dict]:
    """Three checks at once, each in a domain of its own: sim_robot, a user's driver and the
    TwistStamped stand-in (``--move``); one broken driver of each fault (``--move``); and a
    driver on system time checked with ``--clock system`` (robot ``hw``). Robot -> its exit code
    and checks by name."""
    good_domain, broken_domain, system_domain = domains
    good = tmp_path / "good.yaml"  # the stand-in's remapped topics and type come from here
    good.write_text(yaml.safe_dump({"name": "good", "rate_hz": float(RATE), "robots": [
        {"name": "sim", "role": "leader", "initial_pose": [0, 0, 0]},
        {"name": "user", "role": "follower", "initial_pose": [0, 0, 0], "offset": [-0.5, 0],
         "driver": "external"},
        {"name": "standin", "role": "follower", "initial_pose": [0, 0, 0], "offset": [-1, 0],
         "driver": "external", "cmd_vel_type": "twist_stamped",
         "topics": {"odom": "driver/odom", "cmd_vel": "driver/cmd_vel"}},
    ], "edges": ["sim -> user", "sim -> standin"]}))
    broken = [sys.executable, str(TOOLS / "broken_drivers.py")]
    drivers = [
        _start([*broken, "user", "--rate", RATE], good_domain),
        _start([sys.executable, str(TOOLS / "standin_driver.py"), "standin", "--slip", "1.5", "1.5",
                "--rate", RATE, "--odom", "/standin/driver/odom",
                "--cmd-vel", "/standin/driver/cmd_vel"], good_domain),
        *[_start([*broken, fault, "--fault", fault, "--rate", RATE], broken_domain)
          for fault in BROKEN],
        _start([*broken, "hw", "--fault", "other_clock", "--rate", RATE], system_domain),
    ]
    sim = _start([sys.executable, "-c", "from sim_robot.node import main; main()", "--ros-args",
                  "-r", "__ns:=/sim", "-p", "slip_left:=1.5", "-p", "slip_right:=1.5",
                  "-p", f"rate_hz:={RATE}.0"], good_domain)
    try:
        _await_up(drivers)
        began = time.monotonic()
        checks = [_check([*GOOD, "--topology", str(good), "--move"], good_domain),
                  _check([*BROKEN, "--rate", RATE, "--move"], broken_domain),
                  _check(["hw", "--rate", RATE, "--clock", "system", "--move"], system_domain)]
        outs = [c.communicate(timeout=60) for c in checks]
        took = time.monotonic() - began
    finally:
        _stop([*drivers, sim])
    assert checks[1].returncode == 1, outs[1]
    assert took < 40.0  # each within its 15 s (elapsed_s, below), plus the interpreters' start
    report = {}
    for check, (out, err) in zip(checks, outs, strict=True):
        assert out.strip(), err
        data = json.loads(out)
        assert data["elapsed_s"] <= dc.BUDGET_S  # the check, after Python's start
        assert check.returncode == (0 if data["ok"] else 1), err  # 1: a check of a robot failed
        for r in data["robots"]:
            report[r["robot"]] = {"rc": check.returncode,
                                  "checks": {c["name"]: c for c in r["checks"]}}
    return report


def _failed(report: dict, robot: str) -> dict[str, str]:
    return {name: c["detail"] for name, c in report[robot]["checks"].items() if c["ok"] is False}


@pytest.mark.graph
def test_sim_robot_stand_ins_and_broken_drivers(tmp_path: Path, domain_id: int,
                                                second_domain_id: int) -> None:
    """Each broken driver fails the check of its fault, and no other but the load-sensitive
    rate and jitter (the machines are shared: a loaded one delays a driver's timer); sim_robot,
    both stand-ins and a driver on system time checked as one pass every check but those two.
    The realtime test below holds those too."""
    report = _live_check(tmp_path, (domain_id, second_domain_id, next_domain()))
    # a machine so loaded that the swarm's clock ran at a third of real time cuts the commanded
    # phases short (the check says so): those two checks are then not judged here
    cut = {robot for robot, r in report.items()
           if any(c["detail"].startswith("cut short") for c in r["checks"].values())}
    for robot in [*GOOD, "hw"]:
        checks = report[robot]["checks"]
        skipped = {n: c["detail"] for n, c in checks.items() if c["ok"] is None}
        assert set(skipped) <= (DYNAMIC if robot in cut else set()), (robot, skipped)
        assert set(_failed(report, robot)) <= LOAD_SENSITIVE, (robot, _failed(report, robot))
    for fault, check in BROKEN.items():
        failed = _failed(report, fault)
        if not (check in DYNAMIC and fault in cut):
            assert check in failed, (fault, report[fault]["checks"][check])
        assert set(failed) - {check} <= LOAD_SENSITIVE, (fault, failed)
    slow = _failed(report, "slow")["rate"]  # 40 % of the rate, on the clock's ticks
    assert 6.0 < float(slow.split(" Hz by its stamps")[0]) < 10.0, slow
    clock = _failed(report, "other_clock")["clock"]
    assert "system clock" in clock and "use_sim_time:=true" in clock
    assert "system clock" in report["hw"]["checks"]["clock"]["detail"]  # --clock system: passes
    assert "set cmd_vel_type: twist_stamped" in _failed(report, "stamped_cmd")["commands"]
    if cut:
        pytest.skip(f"the watchdog and motion of {', '.join(sorted(cut))} were cut short: "
                    "the machine was too loaded to judge them")
    assert "encoder odometry" in _failed(report, "encoder_odom")["motion"]
    assert "twist-only" in _failed(report, "twist_only")["motion"]


@pytest.mark.graph
@pytest.mark.realtime
def test_on_a_quiet_machine_the_good_drivers_pass_every_check(tmp_path: Path, domain_id: int,
                                                             second_domain_id: int) -> None:
    report = _live_check(tmp_path, (domain_id, second_domain_id, next_domain()))
    for robot in [*GOOD, "hw"]:
        assert report[robot]["rc"] == 0 and not _failed(report, robot), report[robot]
    for fault, check in BROKEN.items():
        assert set(_failed(report, fault)) == {check}, (fault, _failed(report, fault))


@pytest.mark.graph
def test_ctrl_c_ends_a_check_in_order(domain_id: int) -> None:
    check = _start([sys.executable, "-m", "bringup_scripts.cli", "driver-check", "nobody"],
                   domain_id)
    try:
        deadline = time.monotonic() + 30.0
        line = ""
        while "waiting up to" not in line and time.monotonic() < deadline:
            line = check.stderr.readline()  # its DDS is up: the probe waits for the graph
        check.send_signal(signal.SIGINT)
        out, err = check.communicate(timeout=10)
    finally:
        _stop([check])
    assert check.returncode == 130, err
    assert err.strip() == "swarm: interrupted" and out == "", err
