"""Issue 5: external drivers in place of the sim, remapped topics, the driver contract enforced."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, swarm

from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.report import metrics as report
from formation_core.topology import Driver, TopologyError
from swarm_ros import dds

DRIVER = REPO / "tests" / "tools" / "standin_driver.py"
TRIANGLE = topology_file.SHIPPED / "triangle.yaml"


def triangle_with(tmp_path: Path, changes: dict[str, dict], name: str = "mixed") -> Path:
    """triangle.yaml with some robots' entries updated."""
    data = yaml.safe_load(TRIANGLE.read_text())
    data["name"] = name
    for robot in data["robots"]:
        robot.update(changes.get(robot["name"], {}))
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


EXTERNAL = {"driver": "external", "cmd_vel_type": "twist_stamped",
            "topics": {"odom": "driver/odom", "cmd_vel": "driver/cmd_vel"}}


def start_driver(robot: str, pose: tuple[float, float, float], domain: int,
                 cmd_type_topic: str = "driver/cmd_vel") -> subprocess.Popen:
    x, y, th = pose
    return subprocess.Popen(
        [sys.executable, str(DRIVER), robot, "--x", str(x), "--y", str(y), "--theta", str(th),
         "--slip", "1.5", "1.5", "--odom", f"/{robot}/driver/odom",
         "--cmd-vel", f"/{robot}/{cmd_type_topic}"],
        env=dds.environment(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# -- the plan: pure data ---------------------------------------------------------------------


def test_an_external_robot_gets_controllers_but_no_sim_and_its_topics_are_remapped(
        tmp_path: Path) -> None:
    topo = topology_file.load(triangle_with(tmp_path, {"leader": EXTERNAL, "f2": EXTERNAL}))
    assert topo.robot("f2").driver is Driver.EXTERNAL and topo.robot("f1").driver is Driver.SIM
    nodes = plan.plan_nodes(topo)
    sims = {n.robot for n in nodes if n.kind == "sim_robot"}
    assert sims == {"f1", "f3"}
    assert {n.robot for n in nodes if n.kind == "follower_node"} == {"f1", "f2", "f3"}
    f2 = next(n for n in nodes if n.kind == "follower_node" and n.robot == "f2")
    assert dict(f2.parameters)["cmd_vel_stamped"] is True
    args = f2.ros_arguments()
    assert args[0] == "--ros-args"
    assert "/f2/odom:=/f2/driver/odom" in args and "/f2/cmd_vel:=/f2/driver/cmd_vel" in args
    # f1's observer hears the leader: it gets the leader's remap too
    obs = next(n for n in nodes if n.kind == "observer_node" and n.robot == "f1")
    assert "/leader/odom:=/leader/driver/odom" in obs.ros_arguments()
    recorded = plan.recorded_topics(topo)
    assert recorded["/f2/driver/cmd_vel"] == "geometry_msgs/msg/TwistStamped"
    assert "/f2/odom" not in recorded and "/f2/slip_true" not in recorded
    assert "/f1/wheel_odom" in recorded and "/f2/wheel_odom" not in recorded
    assert set(plan.external_topics(topo)) == {"/leader/driver/odom", "/f2/driver/odom"}


@pytest.mark.parametrize("change, expected", [
    ({"driver": "gazebo"}, "robots[2].driver: must be sim or external (got 'gazebo')"),
    ({"topics": {"odom": "driver odom"}}, "robots[2].topics.odom: must be a ROS topic name"),
    ({"topics": {"pose": "/mocap/f2"}}, "robots[2].topics.pose: not a remappable topic"),
    ({"topics": {"odom": "x", "cmd_vel": "x"}}, "odom and cmd_vel must be different topics"),
    ({"cmd_vel_type": "twist_stamp"}, "robots[2].cmd_vel_type: must be twist or twist_stamped"),
    ({"driver_timeout_s": 5}, "only a robot with driver: external waits for a driver"),
    ({"driver": "external", "driver_timeout_s": 0}, "robots[2].driver_timeout_s: must be > 0"),
    ({"cmd_vel_type": "twist", "controller": {"cmd_vel_stamped": True}},
     "cmd_vel_type: contradicts controller.cmd_vel_stamped"),
])
def test_driver_fields_are_validated(tmp_path: Path, change: dict, expected: str) -> None:
    with pytest.raises(TopologyError) as err:
        topology_file.load(triangle_with(tmp_path, {"f2": change}))
    assert expected in str(err.value)
    assert "\n" not in str(err.value)


# -- the graph ---------------------------------------------------------------------------------


@pytest.mark.graph
def test_mixed_swarm_with_independent_drivers_holds_formation(tmp_path: Path,
                                                               domain_id: int) -> None:
    """The leader and f2 run on the stand-in driver (its own plant, TwistStamped, remapped
    topics), f1 and f3 on sim_robot: the swarm tracks and holds formation, judged from the bag.
    In lockstep: the drivers step on /clock like a simulator's, and the run is load-independent."""
    path = triangle_with(tmp_path, {"leader": EXTERNAL, "f2": EXTERNAL})
    topo = topology_file.load(path)
    drivers = [start_driver(r, topo.robot(r).initial_pose, domain_id) for r in ("leader", "f2")]
    try:
        run = swarm("run", str(path), "--lockstep", "--duration", "20", "--out", str(tmp_path),
                    "--name", "bag", "--json", domain=domain_id, timeout=180)
    finally:
        for d in drivers:
            stop(d)
    assert run.returncode == 0, run.stderr
    m = json.loads(run.stdout)
    print("mixed swarm: leader RMSE after 10 s", m["leader_rmse_after_10s_m"],
          "formation RMSE after 10 s", m["formation_rmse_after_10s_m"])
    assert m["followers"] == ["f1", "f2", "f3"]
    assert m["formation_rmse_after_10s_m"] <= 0.1
    assert m["leader_rmse_after_10s_m"] <= 0.1
    # the remapped topics are in the bag under their own names, and the report found them
    series = report.load_series(tmp_path / "bag")
    assert "/leader/odom" in series and "/f2/odom" in series
    assert len(series["/f2/odom"]) == 20 * 50 + 1  # every tick, t = 0 included
    # lockstep: every controller answered every tick, the drivers' robots from the first one on
    # (the clock waits for a controller's first answer while its driver's odometry matches)
    for robot in ("leader", "f1", "f2", "f3"):
        answers = series[f"/{robot}/slip_estimate"]
        said = [ln for ln in run.stderr.splitlines() if ln.startswith("swarm:")]
        assert len(answers) == 20 * 50 + 1 and answers[0, 0] == 0.0, (robot, said)
    assert "/f2/slip_true" not in series  # no sim for f2: nobody knows its true slip
    f2 = series["/f2/slip_estimate"]
    assert abs(f2[-1, 1] - 1.5) < 0.15 and abs(f2[-1, 2] - 1.5) < 0.15  # it found the driver's


@pytest.mark.graph
def test_an_external_driver_that_never_comes_up_times_out_with_one_line(tmp_path: Path,
                                                                      domain_id: int) -> None:
    path = triangle_with(tmp_path, {"f2": {**EXTERNAL, "driver_timeout_s": 3}})
    started = time.monotonic()
    run = swarm("run", str(path), "--out", str(tmp_path), "--name", "bag", domain=domain_id,
                timeout=60)
    took = time.monotonic() - started
    assert run.returncode != 0
    last = run.stderr.strip().splitlines()[-1]
    print(f"{took:.1f} s: {last}")
    assert "robot f2 (driver: external): no publisher of /f2/driver/odom" in last
    assert "within 3 s (driver_timeout_s)" in last
    assert "Traceback" not in run.stderr
    assert took < 30


@pytest.mark.graph
def test_a_driver_taking_the_wrong_command_type_is_refused_by_name(tmp_path: Path,
                                                                  domain_id: int) -> None:
    """The stand-in takes TwistStamped; the topology says Twist: refused before the clock runs."""
    path = triangle_with(tmp_path, {"f2": {**EXTERNAL, "cmd_vel_type": "twist"}})
    driver = start_driver("f2", (-0.1, -0.3, 0.3), domain_id)
    try:
        run = swarm("run", str(path), "--out", str(tmp_path), "--name", "bag", domain=domain_id,
                    timeout=60)
    finally:
        stop(driver)
    assert run.returncode != 0
    last = run.stderr.strip().splitlines()[-1]
    print(last)
    assert ("its driver subscribes /f2/driver/cmd_vel as geometry_msgs/msg/TwistStamped but the "
            "topology sends geometry_msgs/msg/Twist: set cmd_vel_type: twist_stamped") in last


@pytest.mark.graph
def test_the_sim_publishes_encoder_odometry_that_drifts_only_under_slip(tmp_path: Path,
                                                                        domain_id: int) -> None:
    """wheel_odom is what encoders give: exact without slip, wrong under slip (why the laws take
    their pose from odom, the localization-grade pose)."""
    drift = {}
    for slip in (1.0, 1.5):
        data = yaml.safe_load((topology_file.SHIPPED / "leader.yaml").read_text())
        data["defaults"] = {**data.get("defaults", {}), "slip": {"left": slip, "right": slip}}
        data["robots"][0].pop("slip", None)
        path = tmp_path / f"slip{slip}.yaml"
        path.write_text(yaml.safe_dump(data))
        run = swarm("run", str(path), "--lockstep", "--duration", "5", "--out", str(tmp_path),
                    "--name", f"s{slip}", domain=domain_id, timeout=120)
        assert run.returncode == 0, run.stderr
        series = report.load_series(tmp_path / f"s{slip}")
        truth, enc = series["/leader/odom"], series["/leader/wheel_odom"]
        assert len(truth) == len(enc)
        x0, y0, th0 = truth[0, 1:4]  # the odom frame starts at the initial pose
        c, s = math.cos(th0), math.sin(th0)
        ex = x0 + c * enc[:, 1] - s * enc[:, 2]
        ey = y0 + s * enc[:, 1] + c * enc[:, 2]
        drift[slip] = float(np.max(np.hypot(ex - truth[:, 1], ey - truth[:, 2])))
    print("encoder odometry drift over 5 s:", drift)
    assert drift[1.0] < 1e-6
    assert drift[1.5] > 0.5
