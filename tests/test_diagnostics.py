"""Issue 19 item 4: /diagnostics, the robots' live health, and what a run raised.

The computation (swarm_ros/diagnostics.py) is fed synthetic ticks here; what the report makes of
a bag's /diagnostics and /rosout is read from bags written here; one graph test watches a live
lockstep run (its /diagnostics at 1 Hz of simulated time, the hosted nodes' use_sim_time, the
one /clock subscription of their host). Safe mode in a real run: tests/test_dropout.py.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO

from bringup_scripts.bags.reader import bag_topics, read_messages
from bringup_scripts.bags.writer import BagWriter
from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.report.metrics import degradations
from bringup_scripts.report.raised import describe, raised
from formation_core.observer import LeaderEstimate
from swarm_ros import cdr, dds, topics
from swarm_ros import diagnostics as health
from swarm_ros.diagnostics import ERROR, OK, STALE, WARN, Status, SwarmHealth

NS = 1_000_000_000
STEP = 20_000_000  # 50 Hz
LEADER_FOLLOWER = {"leader": health.RobotTopics("/leader/odom", "/leader/slip_estimate", None),
                   "f1": health.RobotTopics("/f1/odom", "/f1/slip_estimate",
                                            "/f1/leader_estimate")}


@pytest.mark.parametrize("name", sorted(p.name for p in topology_file.SHIPPED.glob("*.yaml")))
def test_every_robot_of_every_shipped_topology_is_watched(name: str) -> None:
    topology = topology_file.load(name)
    robots = health.robot_topics(plan.recorded_topics(topology))
    assert list(robots) == [r.name for r in topology.robots]
    for r in topology.robots:
        watched = robots[r.name]
        assert watched.odom == r.topic(topics.ODOM)
        assert watched.slip == f"/{r.name}/slip_estimate"
        assert (watched.estimate is not None) == (r.name != topology.leader.name)


def test_an_external_drivers_remapped_odometry_is_its_own() -> None:
    recorded = {"/clock": "rosgraph_msgs/msg/Clock",
                "/r2/odometry/filtered": topics.ODOM_TYPE, "/r2/slip_estimate": topics.VECTOR_TYPE,
                "/r2/wheel_odom": topics.ODOM_TYPE, "/r3/slip_estimate": topics.VECTOR_TYPE,
                "/mocap/r3": topics.ODOM_TYPE}
    robots = health.robot_topics(recorded)
    assert robots["r2"].odom == "/r2/odometry/filtered"  # not its encoder odometry
    assert robots["r3"].odom == "/mocap/r3"  # the one odometry no robot claims


def _estimate(t_ns: int) -> bytes:
    return cdr.encode_leader_estimate(LeaderEstimate(t_ns / NS, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                     1.0, 0.0, 0.0, 0.0), "world")


def _tick(h: SwarmHealth, t: int, *, odom: bool = True, slip: float | None = 1.5,
          estimate: str = "yes", follower_odom: bool = True) -> list[tuple[int, list[Status]]]:
    """One lockstep tick: the clock, then what the robots publish at it (as a host's turn)."""
    messages = [("/clock", cdr.encode_clock(t))]
    if odom:
        messages.append(("/leader/odom", cdr.encode_odometry(t, 0, 0, 0, 1, 0, "world", "b")))
    if follower_odom:
        messages.append(("/f1/odom", cdr.encode_odometry(t, 0, 0, 0, 1, 0, "world", "b")))
    if estimate == "yes":
        messages.append(("/f1/leader_estimate", _estimate(t)))
    elif estimate == "none":
        messages.append(("/f1/leader_estimate", cdr.encode_no_estimate(t, "world")))
    if slip is not None:
        messages += [(f"/{r}/slip_estimate", cdr.encode_vector3_stamped(t, slip, slip, 0.0))
                     for r in ("leader", "f1")]
    return [c for topic, data in messages if (c := h.heard(topic, data)) is not None]


def _run(h: SwarmHealth, start: int, end: int, **kwargs) -> list[tuple[int, list[Status]]]:
    return [c for t in range(start, end, STEP) for c in _tick(h, t, **kwargs)]


def _by_robot(statuses: list[Status]) -> dict[str, Status]:
    return {s.hardware_id: s for s in statuses}


def test_a_healthy_swarm_is_ok_once_a_second_from_what_is_stamped_in_it() -> None:
    h = SwarmHealth(LEADER_FOLLOWER)
    closed = _run(h, 0, 3 * NS + STEP)
    assert [stamp for stamp, _ in closed] == [NS, 2 * NS, 3 * NS]
    for stamp, statuses in closed:
        s = _by_robot(statuses)
        assert set(s) == {"leader", "f1"} and all(x.level == OK for x in statuses), statuses
        assert s["f1"].name == f"{health.ROBOT_STATUS} f1"
        values = dict(s["f1"].values)
        # 50 odometry messages stamped in [T - 1 s, T), against 50 ticks; the newest 20 ms old
        assert values["odom_rate_hz"] == values["clock_rate_hz"] == "50"
        assert values["odom_age_s"] == values["estimate_age_s"] == "0.02"
        assert values["safe_mode"] == "false" and values["slip_left"] == "1.5"
        assert ("settled" in s["f1"].message) == (stamp > NS)  # no change known at the first


def test_each_fault_has_its_level_and_a_message_that_does_not_change_with_the_numbers() -> None:
    h = SwarmHealth(LEADER_FOLLOWER)
    _run(h, 0, NS)
    # the observer says "no estimate": the follower, still answering, holds still
    closed = _run(h, NS, 2 * NS + STEP, estimate="none")
    f1 = _by_robot(closed[-1][1])["f1"]
    assert f1.level == WARN and f1.message == "safe mode: no fresh leader estimate"
    assert dict(f1.values)["safe_mode"] == "true" and dict(f1.values)["estimate_age_s"] == "1.02"
    # no estimate at all for longer than estimate_timeout_s (0.5 s): stale, the same safe mode
    h = SwarmHealth(LEADER_FOLLOWER)
    _run(h, 0, NS)
    closed = _run(h, NS, 2 * NS + STEP, estimate="absent")
    assert _by_robot(closed[-1][1])["f1"].message == "safe mode: no fresh leader estimate"
    # the leader's plant goes silent, then its controller too
    h = SwarmHealth(LEADER_FOLLOWER)
    _run(h, 0, NS)
    closed = _run(h, NS, 2 * NS + STEP, odom=False)
    leader = _by_robot(closed[-1][1])["leader"]
    assert (leader.level, leader.message) == (ERROR, "odometry silent")
    closed = _run(h, 2 * NS + STEP, 3 * NS + STEP, odom=False, slip=None)
    leader, f1 = (_by_robot(closed[-1][1])[r] for r in ("leader", "f1"))
    assert (leader.level, leader.message) == (ERROR, "odometry silent; controller silent")
    assert (f1.level, f1.message) == (ERROR, "controller silent")  # not safe mode: not answering
    # odometry every other tick: slower than the clock
    h = SwarmHealth(LEADER_FOLLOWER)
    closed = [c for t in range(0, NS + STEP, STEP)
              for c in _tick(h, t, follower_odom=(t // STEP) % 2 == 0)]
    f1 = _by_robot(closed[-1][1])["f1"]
    assert (f1.level, f1.message) == (WARN, "odometry slower than the clock")
    assert dict(f1.values)["odom_rate_hz"] == "25"


def test_a_robot_never_heard_is_stale() -> None:
    h = SwarmHealth({**LEADER_FOLLOWER, "f9": health.RobotTopics("/f9/odom", "/f9/slip_estimate",
                                                                 "/f9/leader_estimate")})
    f9 = _by_robot(_run(h, 0, NS + STEP)[-1][1])["f9"]
    assert f9.level == STALE and f9.message == "no odometry yet; no controller answer yet"


def test_a_second_closes_at_its_first_message_stamped_later_whatever_the_topic() -> None:
    """What arrives stamped T or later counts for the next second, the clock or not."""
    h = SwarmHealth(LEADER_FOLLOWER)
    _run(h, 0, NS)
    late = cdr.encode_odometry(NS, 0, 0, 0, 1, 0, "world", "b")
    stamp, statuses = h.heard("/f1/odom", late)
    assert stamp == NS and dict(_by_robot(statuses)["f1"].values)["odom_rate_hz"] == "50"
    assert h.heard("/clock", cdr.encode_clock(NS)) is None  # that second is closed
    assert h.heard("/some/other", late) is None


def test_diagnostics_encode_to_the_same_bytes_and_read_back() -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    statuses = [Status(WARN, "swarm: robot f1", "safe mode: no fresh leader estimate", "f1",
                       (("safe_mode", "true"), ("estimate_age_s", "0.62"))),
                Status(OK, "swarm: robot leader", "ok", "leader", ())]
    data = health.encode(statuses, 7 * NS + 5)
    assert data == health.encode(list(statuses), 7 * NS + 5)  # no stray padding bytes
    m = deserialize_message(data, DiagnosticArray)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (7, 5)
    assert [(s.level, s.name, s.message, s.hardware_id, [(k.key, k.value) for k in s.values])
            for s in m.status] == [(bytes([x.level]), x.name, x.message, x.hardware_id,
                                    list(x.values)) for x in statuses]


def _log(t_s: float, level: int, name: str, text: str) -> bytes:
    from rcl_interfaces.msg import Log
    from rclpy.serialization import serialize_message

    return serialize_message(Log(level=level, name=name, msg=text))


def _bag_with_warnings(path: Path) -> Path:
    """1 s of live health: f3 in safe mode from 11 to 13 s and again at 15 s, a lockstep
    give-up at 12.5 s, and a node's warning and info on /rosout."""
    from bringup_scripts.bringup.progress import diagnostic

    writer = BagWriter(path)
    writer.add_topic(topics.DIAGNOSTICS, topics.DIAGNOSTICS_TYPE)
    writer.add_topic("/rosout", "rcl_interfaces/msg/Log")
    for t in range(10, 17):
        safe = t in (11, 12, 13, 15)
        f3 = Status(WARN, "swarm: robot f3", "safe mode: no fresh leader estimate", "f3",
                    (("estimate_age_s", f"{t / 7:.3f}"),)) if safe else \
            Status(OK, "swarm: robot f3", "slip estimate settled", "f3", ())
        data = health.encode([Status(OK, "swarm: robot f1", "slip estimate settled", "f1", ()),
                              f3], t * NS)
        writer.write(topics.DIAGNOSTICS, t * NS, data)
        if t == 12:
            writer.write(topics.DIAGNOSTICS, t * NS, data)  # the same array from another bringup
            writer.write(topics.DIAGNOSTICS, int(12.5 * NS), diagnostic(
                topics.LOCKSTEP_STATUS, "f2", "swarm: /f2/slip_estimate did not answer",
                int(12.5 * NS), {"topic": "/f2/slip_estimate", "t_s": "12.5"}))
    writer.write("/rosout", int(10.52 * NS), _log(10.52, 30, "f3.follower_node",
                                                  "no fresh leader estimate: stopping"))
    writer.write("/rosout", int(10.6 * NS), _log(10.6, 20, "f3.follower_node", "an info"))
    writer.close()
    return path


def test_the_report_lists_every_warning_once_and_a_lasting_one_as_one(tmp_path: Path) -> None:
    bag = _bag_with_warnings(tmp_path / "bag")
    got = raised(bag)
    assert [(w["source"], w["level"], w["robot"], w["t_s"], w["until_s"], w["count"])
            for w in got] == [
        ("/rosout", "WARN", "f3", 10.52, 10.52, 1),
        ("/diagnostics", "WARN", "f3", 11.0, 13.0, 3),  # once, though said twice at 12 s
        ("/diagnostics", "WARN", "f2", 12.5, 12.5, 1),
        ("/diagnostics", "WARN", "f3", 15.0, 15.0, 1),  # it came back: a warning of its own
    ]
    assert got[0]["name"] == "f3.follower_node"
    assert describe(got[1]) == ("warn (/diagnostics) at t = 11.00-13.00 s (3 times): f3: "
                                "safe mode: no fresh leader estimate")
    assert describe(got[0]).startswith("warn (/rosout) at t = 10.52 s: f3.follower_node: no fresh")
    # what degraded is the supervisor's alone, not the robots' health
    assert [d["name"] for d in degradations(bag)] == [topics.LOCKSTEP_STATUS]


def test_a_bag_without_diagnostics_or_logs_raised_nothing(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "quiet")
    writer.add_topic("/a", "geometry_msgs/msg/Vector3Stamped")
    writer.write("/a", 0, cdr.encode_vector3_stamped(0, 1, 2, 3))
    writer.close()
    assert raised(tmp_path / "quiet") == []


# -- a live run -----------------------------------------------------------------------------


@pytest.mark.graph
def test_a_live_run_publishes_its_health_and_its_hosted_nodes_say_use_sim_time(
        tmp_path: Path, domain_id: int) -> None:
    """The triangle in lockstep at real-time pace: /diagnostics heard live once a second of
    simulated time with every robot OK, ``use_sim_time`` true on every hosted node (as ``ros2
    param get`` asks), one /clock subscription for the host, and the same arrays in the bag."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import GetParameters
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    duration = 6
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
         "--speed", "1", "--duration", str(duration), "--out", str(tmp_path), "--name", "live",
         "--quiet", "--json"],
        env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    dds.configure(domain_id)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("diagnostics_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    heard: list = []
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, heard.append, 100)
    launches = plan.plan_nodes(topology_file.load("triangle.yaml"))
    answers: dict[str, object] = {}
    try:
        for n in launches:
            client = node.create_client(GetParameters, f"{n.label}/get_parameters")
            assert client.wait_for_service(timeout_sec=60), n.label
            future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
            executor.spin_until_future_complete(future, timeout_sec=20)
            answers[n.label] = future.result().values[0].bool_value if future.done() else None
        # and it stays true: the hub, not the node's own time source, drives its clock
        from rcl_interfaces.msg import Parameter as ParameterMsg
        from rcl_interfaces.msg import ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        setter = node.create_client(SetParameters, "/f1/follower_node/set_parameters")
        assert setter.wait_for_service(timeout_sec=20)
        future = setter.call_async(SetParameters.Request(parameters=[ParameterMsg(
            name="use_sim_time", value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                      bool_value=False))]))
        executor.spin_until_future_complete(future, timeout_sec=20)
        (refused,) = future.result().results
        assert not refused.successful and "clock hub" in refused.reason, refused
        deadline = time.monotonic() + 30  # discovery reports endpoints one by one

        def clock_readers() -> set[str]:
            return {f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                    for i in node.get_subscriptions_info_by_topic(topics.CLOCK)}

        while "/swarm_recorder" not in (clock := clock_readers()) and \
                time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert proc.returncode == 0, err[-2000:]
    assert answers == {n.label: True for n in launches}, answers
    hubs = {n for n in clock if n.startswith("/clock_hub_")}
    assert len(hubs) == 1 and clock - hubs == {"/swarm_recorder"}, clock  # none subscribes twice
    stamps = [m.header.stamp.sec for m in heard]
    # 1 Hz of simulated time, live (the probe may match the recorder's writer after the first)
    assert len(stamps) >= duration - 2 and stamps == list(range(stamps[0], duration + 1)), stamps
    robots = [r.name for r in topology_file.load("triangle.yaml").robots]
    for m in heard:
        assert [s.hardware_id for s in m.status] == robots
        assert all(s.level == bytes([OK]) for s in m.status), [(s.name, s.message) for s in m.status]
    bag = tmp_path / "live"
    recorded = [m.message for m in read_messages(bag, [topics.DIAGNOSTICS])]
    assert [m.header.stamp.sec for m in recorded] == list(range(1, duration + 1))  # once each
    assert "/rosout" in bag_topics(bag)
    metrics = json.loads(out)
    assert metrics["warnings"] == [] and metrics["degraded"] == []
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["message_count"] > 0


def test_the_slip_identifier_is_reported_with_its_noise_estimate() -> None:
    """Issue 24 item 2: a robot's status carries the identifier's uncertainty, the share of its
    gain in use and the pose source's noise, from ``slip_uncertainty`` and ``pose_noise``; every
    shipped topology records both topics for each robot."""
    recorded = plan.recorded_topics(topology_file.load("triangle.yaml"))
    robots = health.robot_topics(recorded)
    assert robots["f2"].uncertainty == "/f2/slip_uncertainty"
    assert robots["f2"].noise == "/f2/pose_noise"
    h = SwarmHealth({"leader": robots["leader"]})
    statuses = []
    for k in range(60):
        t = k * STEP
        for topic, data in (("/clock", cdr.encode_clock(t)),
                            ("/leader/odom", cdr.encode_odometry(t, 0, 0, 0, 1, 0, "world", "b")),
                            ("/leader/slip_uncertainty", cdr.encode_vector3_stamped(t, 0.01, 0.02, 0.5)),
                            ("/leader/pose_noise", cdr.encode_vector3_stamped(t, 0.003, 0.005, 0.0)),
                            ("/leader/slip_estimate", cdr.encode_vector3_stamped(t, 1.5, 1.5, 0.0))):
            closed = h.heard(topic, data)
            if closed is not None:
                statuses += closed[1]
    values = dict(statuses[-1].values)
    assert values["slip_sigma_left"] == "0.01" and values["slip_sigma_right"] == "0.02"
    assert values["identifier_share"] == "0.5"
    assert values["pose_noise_m"] == "0.003" and values["heading_noise_rad"] == "0.005"
    assert values["pose_noise_source"] == "estimated"
