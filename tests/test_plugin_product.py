"""The pytest plugin (``bringup_scripts.testing``) as users get it: loaded by its entry point in a
project of their own, judging bags of swarm runs and bags written by other tools.

The bags of other tools are written here with ``rosbags`` (an independent writer): a leader and a
follower whose positions are built so that the formation error is known in closed form.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts import testing
from bringup_scripts.testing import SwarmBag, SwarmBagError, SwarmRunError

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "bags" / "golden" / "triangle"
DDS_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                 "ROS_DOMAIN_ID", "RMW_IMPLEMENTATION")
RATE_HZ = 50.0
DURATION_S = 10.0
SWITCH_S = 5.0  # the synthetic follower switches to the topology's "line" here
INITIAL, LINE = (-0.4, 0.1), (-0.6, 0.0)  # f1's slots in the synthetic topology [m]


# -- a user's project ------------------------------------------------------------------------


def _user_environment() -> dict[str, str]:
    """The environment of a user's shell: no DDS set up, nothing that points pytest at this repo
    (the plugin must come from the installed package's entry point alone)."""
    env = {k: v for k, v in os.environ.items()
           if k not in DDS_VARIABLES and not k.startswith(("PYTEST_", "PYTHONPATH"))}
    env["SLIPSWARM_GOLDEN"] = str(GOLDEN)
    return env


def _user_pytest(project: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(project)],
                          cwd=project, env=env, capture_output=True, text=True, timeout=240)


USER_TESTS = '''
import os
from pathlib import Path

import pytest

from bringup_scripts.testing import SwarmBag

GOLDEN = Path(os.environ["SLIPSWARM_GOLDEN"])  # a committed bag of swarm run
BARE = Path(os.environ["SLIPSWARM_BARE"])  # the same bag without its topology copy


@pytest.fixture(scope="module")
def golden():
    return SwarmBag(GOLDEN, topology="triangle.yaml")


def test_golden_triangle_holds_formation(golden):
    for follower in ("f1", "f2", "f3"):
        assert golden.formation_error(follower, after=9.5).max() < 0.05
    assert golden.tracking_error(after=5.0).max() < 0.05
    assert golden.slip_estimate("f1") == pytest.approx((1.5, 1.5), rel=0.1)
    assert golden.metrics["followers"] == ["f1", "f2", "f3"]


def test_plugin_came_by_itself_and_left_the_environment_alone(swarm_run, pytestconfig):
    assert pytestconfig.pluginmanager.has_plugin("slipswarm")
    assert callable(swarm_run)
    touched = [k for k in {dds_variables!r} if k in os.environ]
    assert touched == []


def test_bag_without_its_topology():
    SwarmBag(BARE).formation_error("f2")  # fails: no topology copy, none given
'''


def test_a_user_project_judges_a_golden_bag_through_the_entry_point(tmp_path: Path) -> None:
    project = tmp_path / "user_project"
    project.mkdir()
    (project / "test_user.py").write_text(USER_TESTS.format(dds_variables=DDS_VARIABLES))
    bare = tmp_path / "bare"  # a bag as another tool leaves it: metadata.yaml and MCAP files
    bare.mkdir()
    for part in [GOLDEN / "metadata.yaml", *GOLDEN.glob("*.mcap")]:
        shutil.copy(part, bare / part.name)
    env = _user_environment()
    env["SLIPSWARM_BARE"] = str(bare)
    proc = _user_pytest(project, env)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out  # the one failing test below, nothing else
    assert "1 failed, 2 passed" in out, out
    # how a missing topology looks to the user: one line naming the bag and the way out
    assert (f"SwarmBagError: {bare}: formation_error needs the run's topology, and the bag has "
            "no swarm_topology.yaml") in out, out
    assert "SwarmBag(path, topology=FILE)" in out
    assert "KeyError" not in out


@pytest.mark.graph
def test_a_user_project_runs_a_swarm_with_the_fixture(tmp_path: Path, domain_id: int) -> None:
    project = tmp_path / "user_project"
    project.mkdir()
    (project / "test_leader.py").write_text(textwrap.dedent(f'''
        def test_leader_tracks_its_reference(swarm_run):
            run = swarm_run("leader.yaml", duration=3, domain_id={domain_id})
            assert run.leader == "leader"
            assert (run.bag_dir / "swarm_topology.yaml").is_file()
            assert run.tracking_error(after=2.0).max() < 0.05
            assert run.metrics["duration_s"] > 2.9
    '''))
    proc = _user_pytest(project, _user_environment())
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "1 passed" in out, out


def test_importing_the_plugin_leaves_the_environment_unchanged() -> None:
    code = ("import json, os; before = dict(os.environ); import bringup_scripts.testing; "
            "print(json.dumps([k for k in set(before) | set(os.environ) "
            "if before.get(k) != os.environ.get(k)]))")
    proc = subprocess.run([sys.executable, "-c", code], env=_user_environment(), cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == []
    assert not hasattr(testing, "pytest_configure")  # no session-wide hook to set DDS up


# -- bags written by another tool ------------------------------------------------------------


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _header(store, t: float):
    types = store.types
    sec = int(np.floor(t))
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))),
        frame_id="world")


def _odometry(store, t: float, x: float, y: float, theta: float):
    types = store.types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(theta / 2),
                                                          w=np.cos(theta / 2)))
    zero = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return types["nav_msgs/msg/Odometry"](
        header=_header(store, t), child_frame_id="base_link",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36)))


def _vector(store, t: float, x: float, y: float):
    types = store.types
    return types["geometry_msgs/msg/Vector3Stamped"](
        header=_header(store, t), vector=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0))


def _write(path: Path, messages: list[tuple[str, str, float, object]]) -> None:
    """A rosbag2 bag (version 9, MCAP) of ``(topic, type, t [s], message)``, by rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for topic, msgtype, t, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], int(round(t * 1e9)),
                         store.serialize_cdr(msg, msgtype))


def _rotate(theta: np.ndarray, offset: tuple[float, float]) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.column_stack([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])


def _synthetic_run(frame: str, *, follower_odom: bool = True, published_offset: bool = False,
                   until: float = DURATION_S) -> tuple[list, np.ndarray, np.ndarray]:
    """A leader on a circle (radius 2 m, 0.2 rad/s) and f1 near its slot: the messages, their
    stamps and f1's formation error there by construction.

    Without ``published_offset`` f1 keeps its initial slot, off by (0.1 e^(-t/2), 0) m. With it,
    f1 switches to "line" at SWITCH_S and publishes the offset it uses, which is 1 cm off the
    topology's (a follower that misreports where its slot is): f1 sits at what it publishes, so it
    is 1 cm from its true slot throughout."""
    store = _typestore()
    t = np.round(np.arange(0.0, until + 1e-9, 1.0 / RATE_HZ), 6)
    theta = 0.2 * t
    lead = np.column_stack([2.0 * np.sin(theta), 2.0 * (1.0 - np.cos(theta))])

    def world(slot: tuple[float, float]) -> np.ndarray:
        return _rotate(theta, slot) if frame == "leader" else np.tile(slot, (len(t), 1))

    if published_offset:
        slot = np.where((t < SWITCH_S)[:, None], world(INITIAL), world(LINE))
        used = slot + np.array([0.01, 0.0])
        follower = lead + used
        expected = np.full(len(t), 0.01)
    else:
        deviation = np.column_stack([0.1 * np.exp(-t / 2), np.zeros(len(t))])
        follower = lead + world(INITIAL) + deviation
        expected = 0.1 * np.exp(-t / 2)
    messages: list = []
    for k, tk in enumerate(t):
        messages.append(("/leader/odom", "nav_msgs/msg/Odometry", tk,
                         _odometry(store, tk, *lead[k], theta[k])))
        if follower_odom:
            messages.append(("/f1/odom", "nav_msgs/msg/Odometry", tk,
                             _odometry(store, tk, *follower[k], theta[k])))
        if published_offset:
            messages.append(("/f1/formation_offset", "geometry_msgs/msg/Vector3Stamped", tk,
                             _vector(store, tk, *used[k])))
        if tk >= 1.0:  # a slip estimate from t = 1 s on, for f1 only
            messages.append(("/f1/slip_estimate", "geometry_msgs/msg/Vector3Stamped", tk,
                             _vector(store, tk, 1.0 + 0.05 * tk, 1.2)))
    return messages, t, expected


def _topology_file(path: Path, frame: str) -> Path:
    path.write_text(yaml.safe_dump({
        "name": "pair", "rate_hz": RATE_HZ,
        "robots": [
            {"name": "leader", "role": "leader", "initial_pose": [0.0, 0.0, 0.0]},
            {"name": "f1", "role": "follower", "initial_pose": [-0.4, 0.1, 0.0],
             "offset": list(INITIAL), "controller": {"offset_frame": frame}},
        ],
        "edges": ["leader -> f1"],
        "formations": {"line": {"f1": list(LINE)}},
    }))
    return path


@pytest.mark.parametrize("frame", ["world", "leader"])
def test_formation_error_of_a_bag_written_by_another_tool(tmp_path: Path, frame: str) -> None:
    messages, t, expected = _synthetic_run(frame)
    _write(tmp_path / "other_tool", messages)
    bag = SwarmBag(tmp_path / "other_tool", topology=_topology_file(tmp_path / "pair.yaml", frame))
    assert bag.leader == "leader"
    np.testing.assert_allclose(bag.formation_error("f1"), expected, rtol=0, atol=1e-9)
    late = t >= 4.0
    np.testing.assert_allclose(bag.formation_error("f1", after=4.0), expected[late], atol=1e-9)
    window = (t >= 2.0) & (t <= 3.0)
    np.testing.assert_allclose(bag.formation_error("f1", after=2.0, until=3.0), expected[window],
                               atol=1e-9)


@pytest.mark.parametrize("frame", ["world", "leader"])
def test_slots_come_from_the_topology_and_follow_a_switch(tmp_path: Path, frame: str) -> None:
    messages, t, expected = _synthetic_run(frame, published_offset=True)
    _write(tmp_path / "switching", messages)
    bag = SwarmBag(tmp_path / "switching", topology=_topology_file(tmp_path / "pair.yaml", frame))
    error = bag.formation_error("f1")
    # the follower's own report would give 0; the initial slot after the switch, 0.22 m and more
    np.testing.assert_allclose(error, expected, rtol=0, atol=1e-9)
    assert len(error) == len(t)


def test_a_split_bag_is_judged_whole(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader

    messages, t, expected = _synthetic_run("world")
    half = [m for m in messages if m[2] < SWITCH_S], [m for m in messages if m[2] >= SWITCH_S]
    bag_dir = tmp_path / "split"
    _write(bag_dir, half[0])
    _write(tmp_path / "second", half[1])
    first_meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())
    second_meta = yaml.safe_load((tmp_path / "second" / "metadata.yaml").read_text())
    info, other = (m["rosbag2_bagfile_information"] for m in (first_meta, second_meta))
    (second_file,) = other["relative_file_paths"]
    shutil.move(tmp_path / "second" / second_file, bag_dir / "split_1.mcap")
    other["files"][0]["path"] = "split_1.mcap"
    info["relative_file_paths"].append("split_1.mcap")
    info["files"] += other["files"]
    info["message_count"] += other["message_count"]
    start = info["starting_time"]["nanoseconds_since_epoch"]
    info["duration"]["nanoseconds"] = (other["starting_time"]["nanoseconds_since_epoch"]
                                       + other["duration"]["nanoseconds"] - start)
    counts = {c["topic_metadata"]["name"]: c for c in info["topics_with_message_count"]}
    for c in other["topics_with_message_count"]:
        counts[c["topic_metadata"]["name"]]["message_count"] += c["message_count"]
    (bag_dir / "metadata.yaml").write_text(yaml.safe_dump(first_meta))
    with Reader(bag_dir) as reader:  # an independent reader finds every message in the two files
        assert sum(1 for _ in reader.messages()) == len(messages)

    bag = SwarmBag(bag_dir, topology=_topology_file(tmp_path / "pair.yaml", "world"))
    np.testing.assert_allclose(bag.series["/f1/odom"][:, 0], t, atol=1e-9)
    np.testing.assert_allclose(bag.formation_error("f1"), expected, rtol=0, atol=1e-9)


# -- what a bag lacks ------------------------------------------------------------------------


@pytest.fixture
def leader_only(tmp_path: Path) -> SwarmBag:
    """A bag with the leader's odometry and f1's slip estimate, no /f1/odom, no reference."""
    messages, _, _ = _synthetic_run("world", follower_odom=False)
    _write(tmp_path / "leader_only", messages)
    return SwarmBag(tmp_path / "leader_only",
                    topology=_topology_file(tmp_path / "pair.yaml", "world"))


@pytest.mark.parametrize(("judge", "topic"), [
    (lambda bag: bag.formation_error("f1"), "/f1/odom"),
    (lambda bag: bag.tracking_error(), "/leader/reference"),
    (lambda bag: bag.slip_estimate("leader"), "/leader/slip_estimate"),
])
def test_a_missing_topic_is_one_line_naming_it_and_the_bag(leader_only: SwarmBag, judge,
                                                           topic: str) -> None:
    with pytest.raises(SwarmBagError) as raised:
        judge(leader_only)
    message = str(raised.value)
    assert message.startswith(f"{leader_only.bag_dir}: no {topic} messages in the bag")
    assert "\n" not in message


def test_a_bag_without_topology_says_what_is_missing(tmp_path: Path) -> None:
    messages, _, _ = _synthetic_run("world")
    _write(tmp_path / "bare", messages)
    bag = SwarmBag(tmp_path / "bare")
    with pytest.raises(SwarmBagError, match=r"formation_error needs the run's topology.*"
                                            r"swarm_topology\.yaml.*topology=FILE"):
        bag.formation_error("f1")
    with pytest.raises(SwarmBagError, match="which robot leads"):
        bag.tracking_error()
    with pytest.raises(SwarmBagError, match="'f2' is not a follower of topology pair"):
        SwarmBag(tmp_path / "bare", topology=_topology_file(tmp_path / "pair.yaml", "world")
                 ).formation_error("f2")


def test_a_path_that_is_no_bag_or_a_broken_topology_is_one_line(tmp_path: Path) -> None:
    nothing = tmp_path / "nothing"
    with pytest.raises(SwarmBagError) as raised:
        _ = SwarmBag(nothing).metrics
    assert str(raised.value).startswith(f"{nothing}: ") and str(raised.value).count(str(nothing)) == 1
    broken = tmp_path / "broken.yaml"
    broken.write_text("robots: []\n")
    with pytest.raises(SwarmBagError, match=r"broken\.yaml: robots: must be a non-empty list"):
        SwarmBag(nothing, topology=broken).formation_error("f1")


def test_slip_estimate_in_force_at_a_time(leader_only: SwarmBag) -> None:
    assert leader_only.slip_estimate("f1", at=0.5) is None  # before the first sample (t = 1 s)
    assert leader_only.slip_estimate("f1", at=1.0) == pytest.approx((1.05, 1.2), abs=1e-12)
    assert leader_only.slip_estimate("f1", at=2.01) == pytest.approx((1.1, 1.2), abs=1e-12)
    assert leader_only.slip_estimate("f1") == pytest.approx((1.5, 1.2), abs=1e-12)


# -- lockstep give-ups -----------------------------------------------------------------------

GIVE_UPS = [{"topic": "/f2/slip_estimate", "t_s": 3.2}, {"topic": "/f3/odom", "t_s": 10.04}]


def _with_metrics(metrics: dict) -> SwarmBag:
    bag = SwarmBag("/nonexistent/bag")
    bag.__dict__["metrics"] = metrics  # as run_swarm does with what the run printed
    return bag


def test_lockstep_give_ups_fail_a_run_unless_a_dropout_is_expected() -> None:
    bag = _with_metrics({"lockstep_give_ups": GIVE_UPS})
    with pytest.raises(SwarmRunError) as raised:
        testing.check_give_ups(bag, what="swarm run triangle.yaml")
    assert str(raised.value) == (
        "swarm run triangle.yaml: the run had lockstep give-ups: /f2/slip_estimate at t = 3.20 s, "
        "/f3/odom at t = 10.04 s; pass expect_dropout=True if the test kills a robot")
    testing.check_give_ups(bag, expect_dropout=True)  # a test that kills robots on purpose
    for quiet in ({"lockstep_give_ups": []}, {}):
        testing.check_give_ups(_with_metrics(quiet))


def test_a_crashed_robot_process_fails_a_run_too() -> None:
    crash = {"name": "swarm: host", "robot": "f2", "t_s": 4.0,
             "message": "swarm: host_f2 (f2) exited with code -11 at t = 4.00 s: the swarm runs on"}
    with pytest.raises(SwarmRunError, match=r"host_f2 \(f2\) exited with code -11"):
        testing.check_give_ups(_with_metrics({"lockstep_give_ups": [], "degraded": [crash]}))
    testing.check_give_ups(_with_metrics({"degraded": [crash]}), expect_dropout=True)


def test_run_swarm_checks_the_give_ups_of_what_the_run_printed(tmp_path: Path,
                                                              monkeypatch) -> None:
    printed = json.dumps({"robots": ["leader"], "lockstep_give_ups": GIVE_UPS[:1]})

    def run(args, env, timeout_s, what):
        return subprocess.CompletedProcess(args, 0, printed, "")

    monkeypatch.setattr(testing, "_run_bounded", run)  # no process, so no DDS either:
    monkeypatch.setattr(testing.dds, "environment", lambda domain: {})
    with pytest.raises(SwarmRunError, match=r"/f2/slip_estimate at t = 3\.20 s"):
        testing.run_swarm("leader.yaml", tmp_path, 1.0, domain_id=1)
    bag = testing.run_swarm("leader.yaml", tmp_path, 1.0, domain_id=1, expect_dropout=True)
    assert bag.metrics["lockstep_give_ups"] == GIVE_UPS[:1]
