"""The leader scenario through the real ROS graph (rclpy, Fast DDS on loopback), judged from bags."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, swarm
from rosbags.highlevel import AnyReader

from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.report.metrics import load_series
from swarm_ros import dds, topics

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

# module fixtures (recorded runs) made once: one pytest-xdist worker takes the module
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group("leader_run")]


@pytest.fixture(scope="module")
def leader_run(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest):
    """The paper's Part 1 (slip 1.5 on both wheels), 60 s of simulated time, default mode, in
    lockstep: what is judged is the control, whatever the machine's load."""
    from bringup_scripts.testing import next_domain

    out = tmp_path_factory.mktemp("runs")
    proc = swarm("run", "leader.yaml", "--duration", "60", "--lockstep", "--out", str(out),
                 "--name", "adaptive", "--json", "--quiet", domain=next_domain())
    assert proc.returncode == 0, proc.stderr
    return out / "adaptive", json.loads(proc.stdout)


def test_default_mode_tracks_within_5cm_and_estimates_the_slip(leader_run) -> None:
    bag, metrics = leader_run
    print("leader RMSE (adaptive):", metrics["leader_rmse_m"], "slip settles at",
          metrics["slip_settling_time_s"])
    assert metrics["duration_s"] == pytest.approx(60.0, abs=0.05)
    assert metrics["leader_rmse_m"] <= 0.05
    # judged again from the raw series, not only from the report's own numbers
    est = load_series(bag)["/leader/slip_estimate"]
    late = est[:, 0] >= 20.0
    assert late.sum() > 1000
    np.testing.assert_allclose(est[late, 1:3], 1.5, rtol=0.02)
    assert metrics["slip_estimate"]["leader"]["left"] == pytest.approx(1.5, rel=0.02)
    assert metrics["slip_settling_time_s"]["leader"] <= 20.0


def test_recorded_bag_opens_with_two_independent_readers_and_holds_every_topic(leader_run) -> None:
    bag, _ = leader_run
    expected = plan.recorded_topics(topology_file.load("leader.yaml"))
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert set(expected) <= set(counts)
    with AnyReader([bag]) as reader:
        seen = {c.topic: c.msgtype for c in reader.connections}
        per_topic: dict[str, int] = {}
        for conn, _, _raw in reader.messages():
            per_topic[conn.topic] = per_topic.get(conn.topic, 0) + 1
    for topic, msgtype in expected.items():
        assert seen[topic] == msgtype
        if topic.rsplit("/", 1)[-1] in topics.ON_EVENT:  # nothing refused in a clean run
            assert counts[topic] == 0 and topic not in per_topic, topic
            continue
        assert per_topic[topic] == counts[topic] > 0
    # 60 s at 50 Hz: every odometry sample from t = 0 to t = 60 s is there
    assert counts["/leader/odom"] == 3001
    mcap_file = bag / meta["relative_file_paths"][0]
    odom = [m for m in read_ros2_messages(mcap_file, topics=["/leader/odom"])]
    assert len(odom) == 3001
    assert odom[0].ros_msg.header.frame_id == "world"
    assert odom[0].ros_msg.child_frame_id == "leader/base_link"
    assert odom[0].ros_msg.pose.pose.position.x == pytest.approx(0.2)


@pytest.mark.parametrize("mode", ["paper", "fixed"])
def test_paper_and_fixed_modes_run_and_report_their_rmse(
    tmp_path: Path, domain_id: int, leader_run, mode: str
) -> None:
    source = topology_file.resolve("leader.yaml").read_text()
    topo = tmp_path / f"leader_{mode}.yaml"
    topo.write_text(source.replace("mode: adaptive", f"mode: {mode}"))
    proc = swarm("run", str(topo), "--duration", "30", "--lockstep", "--out", str(tmp_path),
                 "--name", mode, "--json", "--quiet", domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    print(f"leader RMSE ({mode}, 30 s):", metrics["leader_rmse_m"])
    assert np.isfinite(metrics["leader_rmse_m"])
    _, adaptive = leader_run
    assert metrics["leader_rmse_m"] > 2 * adaptive["leader_rmse_m"]
    if mode == "fixed":
        assert metrics["slip_estimate"]["leader"] == {"left": 1.0, "right": 1.0}


def test_report_prints_the_same_metrics_for_the_bag(leader_run) -> None:
    bag, metrics = leader_run
    proc = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "report", str(bag),
                           "--json"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    again = json.loads(proc.stdout)
    assert again["leader_rmse_m"] == metrics["leader_rmse_m"]
    assert again["slip_estimate"] == metrics["slip_estimate"]


def test_ctrl_c_mid_run_leaves_a_bag_that_opens(tmp_path: Path, domain_id: int) -> None:
    proc = subprocess.Popen(
        # lockstep paced at real time: the run is mid-way when the signal comes, on any machine
        [sys.executable, "-m", "bringup_scripts.cli", "run", "leader.yaml", "--duration", "60",
         "--lockstep", "--speed", "1", "--out", str(tmp_path), "--name", "cut"],
        env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        assert proc.stderr is not None
        for line in proc.stderr:  # progress lines: wait until simulated time runs
            if "t =" in line and float(line.split("t =")[1].split()[0]) >= 2.0:
                break
            assert time.monotonic() < deadline, "the run never started"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    bag = tmp_path / "cut"
    with AnyReader([bag]) as reader:
        n = sum(1 for _ in reader.messages())
    assert n > 100
    assert "tracking RMSE" in out


BAD_FILES = {
    "unknown_key.yaml": "robots:\n  - {name: leader, role: leader, initial_pose: [0, 0, 0], hat: 1}\n",
    "not_yaml.yaml": "robots: [\n",
    "wrong_type.yaml": "robots:\n  - {name: leader, role: leader, initial_pose: [0, zero, 0]}\n",
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_cli_rejects_a_malformed_topology_with_one_line_and_exit_2(
    tmp_path: Path, domain_id: int, name: str
) -> None:
    path = tmp_path / name
    path.write_text(BAD_FILES[name])
    proc = swarm("run", str(path), "--duration", "1", "--out", str(tmp_path), domain=domain_id,
                 timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"swarm: error: {path}: ")
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_report_on_a_missing_bag_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "report",
                           str(tmp_path / "nothing")], capture_output=True, text=True, timeout=60,
                          cwd=REPO)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_graph_realises_the_sampled_data_law_of_the_reference_model(leader_run) -> None:
    """The nodes compute exactly what formation_core.simulate computes at the same timing."""
    from formation_core.kinematics import ConstantSlip, WheelGeometry
    from formation_core.leader import LeaderGains, LeaderMode
    from formation_core.simulate import simulate_leader
    from swarm_ros.params import LEADER_CONTROLLER, identifier_gains, node_defaults

    bag, metrics = leader_run
    topo = topology_file.load("leader.yaml")
    p = node_defaults(LEADER_CONTROLLER)
    gains = LeaderGains(p["k0"], p["k10"], p["k20"],
                        (p["adaptation_gain_left"], p["adaptation_gain_right"]),
                        (p["slip_min"], p["slip_max"]), p["reverse_smoothing_m_s"])
    leader = topo.leader
    assert leader.reference is not None
    model = simulate_leader(leader.reference.profile, leader.reference.initial_pose,
                            leader.initial_pose, gains, LeaderMode.ADAPTIVE,
                            WheelGeometry(0.05, 0.10, 200.0), 60.0, ConstantSlip(*leader.slip),
                            control_period_s=1 / topo.rate_hz, zoh_compensation=True,
                            identifier=identifier_gains(p))
    odom = load_series(bag)["/leader/odom"]
    np.testing.assert_allclose(odom[:, 0], model.time_s, atol=1e-9)
    gap = np.hypot(*(odom[:, 1:3] - model.pose[:, :2]).T)
    print(f"graph vs model: median {np.median(gap):.2e} m, max {gap.max():.2e} m")
    assert np.median(gap) < 1e-3
    assert metrics["leader_rmse_m"] == pytest.approx(model.rmse_m, rel=0.1)


def test_one_process_per_node_runs_the_same_scenario(tmp_path: Path, domain_id: int) -> None:
    proc = swarm("run", "leader.yaml", "--duration", "20", "--lockstep", "--process-per-node",
                 "--out", str(tmp_path), "--name", "split", "--json", "--quiet", domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    logs = sorted(p.name for p in (tmp_path / "split.logs").glob("*.log"))
    assert logs == ["host_0.log", "host_1.log", "host_2.log"]  # sim, reference, controller
    from bringup_scripts.report.golden import GOLDEN_DIR, differences

    # three processes, same lockstep result as the one-process golden run
    assert differences(GOLDEN_DIR / "leader", tmp_path / "split", atol=1e-6) == []
