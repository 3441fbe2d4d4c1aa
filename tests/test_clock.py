"""Issue 25, items 1, 3 and 5: any driver on /clock in lockstep, a driver on the wrong clock
caught by name, and what the report says of a robot with no recorded truth.

The drivers are tests/tools/drivers/unicycle_driver.py (plain rclpy, nothing of this project),
of three kinds: a sim-time timer, one odometry per /clock message, a plant stepped by its
commands. Longer loops (10 runs of each): tests/tools/drivers/runs.py.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, swarm

from bringup_scripts.bringup import check, topology_file
from bringup_scripts.bringup.barrier import Barrier
from bringup_scripts.bringup.drivers import DriverError, ExternalDrivers
from bringup_scripts.report import metrics as report
from swarm_ros import convert, dds

DRIVER = REPO / "tests" / "tools" / "drivers" / "unicycle_driver.py"
SLIP = (1.3, 1.2)
DURATION_S = 8.0  # f2 is within 5 cm from about 6 s (runs.py gives the 20 s figures)
SETTLED_S = 4.0  # from here on f2's path is judged against the sim's


def triangle_with_f2(tmp_path: Path, external: bool, **f2: object) -> Path:
    """triangle.yaml, f2's wheels slipping 1.3 / 1.2, f2 on an external driver or on sim_robot."""
    data = yaml.safe_load((topology_file.SHIPPED / "triangle.yaml").read_text())
    data["name"] = "f2_external" if external else "f2_sim"
    for r in data["robots"]:
        if r["name"] == "f2":
            r["slip"] = {"left": SLIP[0], "right": SLIP[1]}
            if external:
                r.update({"driver": "external", **f2})
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def start_driver(kind: str, domain: int, *extra: str) -> subprocess.Popen:
    # f2's initial pose in triangle.yaml
    return subprocess.Popen(
        [sys.executable, str(DRIVER), "--ns", "f2", "--kind", kind, "--slip", *map(str, SLIP),
         "--x", "-0.1", "--y", "-0.3", "--theta-deg", "17", *extra],
        env=dds.environment(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> str:
    """Stop a driver; its stderr (a driver must not have crashed: checked by the caller)."""
    if proc.poll() is None:
        proc.terminate()
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def lockstep_run(path: Path, tmp_path: Path, name: str, domain: int,
                 kind: str | None) -> tuple[dict, dict[str, np.ndarray], str]:
    driver = start_driver(kind, domain) if kind else None
    try:
        run = swarm("run", str(path), "--lockstep", "--duration", str(DURATION_S), "--out",
                    str(tmp_path), "--name", name, "--json", domain=domain, timeout=240)
    finally:
        err = stop(driver) if driver else ""
    assert run.returncode == 0, run.stderr[-3000:]
    assert "Traceback" not in err, err
    return json.loads(run.stdout), report.load_series(tmp_path / name), run.stderr


# -- laws of the bookkeeping: no DDS ---------------------------------------------------------


def _answer(stamp_ns: int) -> bytes:
    return convert.vector3_cdr(stamp_ns, np.ones(2))


def test_an_external_robot_is_waited_for_only_from_its_first_answer() -> None:
    b = Barrier(["/f1/slip_estimate", "/f2/slip_estimate"],
                provisional={"/f2/slip_estimate": "/f2/odom"})
    b.heard("/f1/slip_estimate", _answer(0))
    assert b.answered(0)  # f2's driver has said nothing: t = 0 is not waited for on its account
    assert b.first_answers_due(0) == ([], ["/f2/slip_estimate"])
    assert not b.first_answers_in(0, 0.1, odometry_s=0.25, answer_s=2.0)  # its grace runs
    assert b.first_answers_in(0, 0.3, odometry_s=0.25, answer_s=2.0)  # no odometry came in it
    b.driver_heard("/f2/odom", 20_000_000)  # a sim-time timer's first odometry, one period late
    assert b.first_answers_due(20_000_000) == (["/f2/slip_estimate"], [])
    assert not b.first_answers_in(20_000_000, 0.3, odometry_s=0.25, answer_s=2.0)  # its answer
    b.heard("/f1/slip_estimate", _answer(20_000_000))
    b.heard("/f2/slip_estimate", _answer(20_000_000))
    assert b.provisional == [] and b.answered(20_000_000)
    b.heard("/f1/slip_estimate", _answer(40_000_000))
    assert not b.answered(40_000_000)  # from its first answer on, f2 is waited for every tick
    assert b.waiting(40_000_000) == ["/f2/slip_estimate"]


def _drivers(tmp_path: Path, system_time: bool = False) -> tuple[ExternalDrivers, list[str]]:
    said: list[str] = []
    topo = topology_file.load(triangle_with_f2(tmp_path, external=True, driver_timeout_s=3))
    return ExternalDrivers(topo, None, 50.0, said.append, system_time=system_time), said


def _odometry(stamp_s: float):  # noqa: ANN202 - a message
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.frame_id = "world"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_s * 1e9), 10**9)
    return msg


def test_a_driver_stamping_system_time_in_a_sim_time_swarm_is_one_line_naming_both(
        tmp_path: Path) -> None:
    drivers, _ = _drivers(tmp_path)
    drivers.heard("/f2/odom", _odometry(time.time()), clock_ns=0)  # before the clock started
    with pytest.raises(DriverError) as err:
        drivers.check_running()
    text = str(err.value)
    print(text)
    assert "\n" not in text
    assert text.startswith("robot f2 (driver: external): /f2/odom is stamped 17")
    assert "on system time (the wall clock), but the swarm runs on simulated time from /clock" \
        in text
    assert "use_sim_time:=true" in text and "--system-time" in text


def test_a_sim_time_driver_in_a_system_time_swarm_is_caught_the_other_way(tmp_path: Path) -> None:
    drivers, _ = _drivers(tmp_path, system_time=True)
    drivers.heard("/f2/odom", _odometry(12.34), clock_ns=time.time_ns())
    with pytest.raises(DriverError, match=r"stamped 12\.340 s, on a simulated clock, but the "
                                          r"swarm runs on system time .*use_sim_time:=false"):
        drivers.pending(_NoGraph(), time.monotonic())


def test_a_driver_that_never_publishes_is_told_so_not_sent_to_the_clock(tmp_path: Path) -> None:
    drivers, _ = _drivers(tmp_path)
    drivers.clock_started(now_s=0.0)
    drivers.heard("/f2/odom", _odometry(0.02), clock_ns=20_000_000)  # on the clock: fine
    drivers.check_running(now_s=1.0)
    drivers2, _ = _drivers(tmp_path)
    drivers2.clock_started(now_s=0.0)
    with pytest.raises(DriverError, match="not one message came in 3 s after the clock started"):
        drivers2.check_running(now_s=3.5)


class _NoGraph:
    """A node whose graph has the driver in place (pending then only judges the clock)."""

    def get_publishers_info_by_topic(self, topic: str) -> list:
        return []


def test_the_report_does_not_judge_an_estimate_without_truth_as_unsettled() -> None:
    text = report.format_text({"bag": "b", "duration_s": 1.0,
                               "slip_estimate": {"f2": {"left": 1.3, "right": 1.2},
                                                 "f1": {"left": 1.4, "right": 1.4}},
                               "slip_true": {"f1": {"left": 1.5, "right": 1.5}},
                               "slip_settling_time_s": {"f1": None}})
    print(text)
    assert ("slip f2: estimate left 1.300 right 1.200; no true slip was recorded (an external "
            "driver's robot): nothing to judge the estimate against") in text
    assert "slip f1: estimate left 1.400 right 1.400 (true 1.500 / 1.500), not settled" in text


def test_check_says_which_robots_are_external(tmp_path: Path) -> None:
    path = triangle_with_f2(tmp_path, external=True)
    text = check.describe(topology_file.load(path), str(path))
    assert "external drivers: f2 (start them before `swarm run`" in text
    f2 = next(line for line in text.splitlines() if line.strip().startswith("f2 "))
    assert "driver: external (odometry /f2/odom, commands /f2/cmd_vel)" in f2
    assert "slip 1.3" not in f2  # the topology's slip is not the robot's


# -- the graph ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def on_sim(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict[str, np.ndarray]]:
    """The same scenario with f2 on sim_robot: what a driver's run is compared with."""
    from bringup_scripts.testing import next_domain

    tmp = tmp_path_factory.mktemp("on_sim")
    m, series, _ = lockstep_run(triangle_with_f2(tmp, external=False), tmp, "sim", next_domain(),
                                None)
    return m, series


@pytest.mark.graph
@pytest.mark.xdist_group("clock_drivers")
# the kind publishing on each /clock message is tests/test_drivers.py's stand-in too (its mixed
# swarm in lockstep); all three, 10 runs each: tests/tools/drivers/runs.py (docs/drivers.md)
@pytest.mark.parametrize("kind", ["timer", "command"])
def test_a_driver_of_each_kind_joins_a_lockstep_run(kind: str, tmp_path: Path, domain_id: int,
                                                     on_sim: tuple) -> None:
    """Judged from the bag: f2 answers every tick from its driver's first odometry on, holds its
    slot within 1 cm of the same run on sim_robot, and its slip estimate finds the driver's."""
    m, series, stderr = lockstep_run(triangle_with_f2(tmp_path, external=True), tmp_path, "bag",
                                     domain_id, kind)
    sim_m, sim_series = on_sim
    ticks = int(DURATION_S * 50) + 1
    assert m["followers"] == ["f1", "f2", "f3"] and not m["degraded"], stderr
    odom, answers = series["/f2/odom"], series["/f2/slip_estimate"]
    first = answers[0, 0]
    assert first <= 0.2, first  # a timer's first at 0.02 s, a command-stepped plant's by 0.1 s
    # one answer per tick from the first on, each at its tick (lockstep waited for every one)
    expected = np.round(np.arange(round(first * 50), ticks) / 50, 9)
    np.testing.assert_allclose(answers[:, 0], expected, atol=1e-9)
    assert odom[0, 0] == pytest.approx(first) and len(odom) >= len(expected)
    for r in ("leader", "f1", "f3"):
        assert len(series[f"/{r}/slip_estimate"]) == ticks
    rmse, rmse_sim = m["formation_rmse_m"], sim_m["formation_rmse_m"]
    est = m["slip_estimate"]["f2"]
    slip_error = max(abs(est["left"] - SLIP[0]), abs(est["right"] - SLIP[1]))
    # f2's path is the sim's within 1 cm once settled
    t = sim_series["/f2/odom"][:, 0]
    after = t >= SETTLED_S
    gap = np.hypot(*(np.interp(t[after], odom[:, 0], odom[:, k]) - sim_series["/f2/odom"][after, k]
                     for k in (1, 2)))
    print(f"{kind}: first answer at {first:.2f} s, formation RMSE {rmse:.4f} m (sim "
          f"{rmse_sim:.4f} m), f2's path from the sim's after {SETTLED_S:g} s: at most "
          f"{gap.max():.4f} m, slip error {slip_error:.4f}")
    assert abs(rmse - rmse_sim) < 0.01
    assert gap.max() < 0.01
    assert slip_error < 0.03


@pytest.mark.graph
def test_a_driver_on_system_time_in_a_sim_time_swarm_stops_the_run_in_one_line(
        tmp_path: Path, domain_id: int) -> None:
    driver = start_driver("system", domain_id)
    started = time.monotonic()
    try:
        run = swarm("run", str(triangle_with_f2(tmp_path, external=True)), "--duration", "5",
                    "--out", str(tmp_path), "--name", "bag", domain=domain_id, timeout=120)
    finally:
        stop(driver)
    last = run.stderr.strip().splitlines()[-1]
    print(f"{time.monotonic() - started:.1f} s, exit {run.returncode}: {last}")
    assert run.returncode == 1 and "Traceback" not in run.stderr
    assert last.startswith("swarm: error: robot f2 (driver: external): /f2/odom is stamped ")
    assert "on system time (the wall clock), but the swarm runs on simulated time" in last


def test_the_stand_in_driver_refuses_bad_arguments_in_one_line() -> None:
    run = subprocess.run([sys.executable, str(DRIVER), "--ns", "f2", "--slip", "0", "1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip().splitlines()[-1].endswith(
        "--slip, --rate, --wheel-radius and --half-track must be finite and > 0")
    assert "Traceback" not in run.stderr


# -- a swarm on system time (item 2) -----------------------------------------------------------


@pytest.mark.parametrize("option, refused", [
    ({"lockstep": True}, "--lockstep"), ({"speed": 2.0, "speed_given": True}, "--speed"),
    ({"external_clock": True}, "--external-clock"), ({"kills": (("f1", 3.0),)}, "--kill"),
])
def test_system_time_refuses_what_needs_the_simulated_clock_in_one_line(
        option: dict, refused: str) -> None:
    from bringup_scripts.bringup.options import RunOptionError, RunOptions, validate

    with pytest.raises(RunOptionError) as err:
        validate(topology_file.load("triangle.yaml"), RunOptions(system_time=True, **option))
    assert str(err.value) == (f"{refused} needs the swarm's simulated clock: --system-time runs "
                              "on the wall clock, in real time only")


@pytest.mark.graph
def test_a_swarm_on_system_time_has_no_clock_and_reports_from_its_first_message(
        tmp_path: Path, domain_id: int) -> None:
    """Bringup, recorder, report and /diagnostics on system time, judged from the bag: no /clock,
    every stamp system time, every node use_sim_time false, times reported from the first
    message, the leader tracking and diagnosed each second."""
    from bringup_scripts.bags.reader import bag_topics, read_messages, read_raw

    started = time.time()
    run = swarm("run", "leader.yaml", "--system-time", "--duration", "5", "--out", str(tmp_path),
                "--name", "bag", "--json", domain=domain_id, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    m = json.loads(run.stdout)
    bag = tmp_path / "bag"
    assert "/clock" not in bag_topics(bag)
    stamps = [convert.raw_stamp_ns(x.data) / 1e9 for x in read_raw(bag, ["/leader/odom"])]
    assert started - 60 < stamps[0] < stamps[-1] < time.time()
    assert m["clock"] == "system" and m["started_at_s"] == pytest.approx(stamps[0], abs=1.0)
    assert 5.0 <= m["duration_s"] < 60.0  # from the first message, not since 1970
    assert m["leader_rmse_m"] < 0.1, m["leader_rmse_m"]
    statuses = [s for d in read_messages(bag, ["/diagnostics"]) for s in d.message.status
                if s.name == "swarm: robot leader"]
    assert len(statuses) >= 3 and statuses[-1].level == 0, [s.message for s in statuses]
    text = report.format_text(report.compute(bag))
    assert "s on system time, times from its first message at " in text.splitlines()[0]
    assert "use_sim_time" not in run.stderr and "Traceback" not in run.stderr


@pytest.mark.graph
def test_a_stand_in_driver_on_system_time_holds_its_slot(tmp_path: Path, domain_id: int) -> None:
    """Item 2: a hardware-style driver (system time, its own timer, off any tick) in a swarm
    on system time. Before the follower answered at once on system time, every odometry waited
    for an estimate that arrived after the next one, and f2 was 0.4-3.7 m off its slot."""
    from bringup_scripts.report import metrics as report_metrics

    driver = start_driver("system", domain_id)
    try:
        run = swarm("run", str(triangle_with_f2(tmp_path, external=True)), "--system-time",
                    "--duration", "20", "--out", str(tmp_path), "--name", "bag", "--json",
                    domain=domain_id, timeout=180)
    finally:
        said = stop(driver)
    assert run.returncode == 0, run.stderr[-3000:] + said
    m = report_metrics.compute(tmp_path / "bag")
    assert "f2" in m["followers"] and not m.get("absent"), m.get("absent")
    # 0.0073 m on a quiet machine (tests/tools/drivers/runs.py), 0.13 m in a CI run beside a
    # second worker (f1 0.03, f3 0.07 there): real time under load. Before the fix: 0.4-3.7 m.
    assert m["follower_rmse_after_10s_m"]["f2"] < 0.3, m["follower_rmse_after_10s_m"]
