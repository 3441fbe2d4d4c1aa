"""Bad input, issue 7 item 5: malformed topology files and non-finite or absurd messages.

Part A: every file of ``tests/data/malformed/`` (its first line says the fault and the fragment the
error must contain) is refused by ``swarm check`` with exit code 2 and exactly one stderr line
``swarm: error: <file>: ...``, never a traceback, in bounded time and memory; and a hypothesis fuzz
of valid topologies (keys dropped, types swapped, NaN, huge and random values) either parses to a
topology that the bringup can plan, or raises one one-line TopologyError.

Part B: each node kind alone, in its own rclpy context with a fake clock, gets NaN, +-inf and
absurd values on every input topic, interleaved with good messages: it stays alive, everything it
publishes is finite, and it says so in a throttled warning, not one line per bad message.
"""
from __future__ import annotations

import copy
import contextlib
import io
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import REPO, swarm
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bringup_scripts import cli
from bringup_scripts.bench.fuzz import CHUNKS, DAMAGE, damage
from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.bringup.topology_parser import parse_topology
from formation_core.scenario import ModelError
from formation_core.topology import Topology, TopologyError
from swarm_ros.params import SET_BY_TOPOLOGY, swarm_config

CORPUS_DIR = REPO / "tests" / "data" / "malformed"
CORPUS = sorted(CORPUS_DIR.glob("*.yaml"))
HEADER = re.compile(rb"^# (?P<fault>.+) -> expect: (?P<fragment>.+)$")
MAX_MESSAGE = 400  # characters of one error line besides the file's path (a temporary
#                   directory's path is longer under some runners: pytest-xdist's popen-gw1)


def header(path: Path) -> tuple[str, str]:
    """(fault, expected fragment) from the file's first line."""
    match = HEADER.match(path.read_bytes().split(b"\n", 1)[0])
    assert match, f"{path.name}: first line must be '# <fault> -> expect: <fragment>'"
    return match["fault"].decode(), match["fragment"].decode()


# -- Part A: the malformed corpus -------------------------------------------------------------


def test_the_corpus_has_at_least_30_distinct_faults() -> None:
    faults = {header(p)[0] for p in CORPUS}
    assert len(CORPUS) >= 30 and len(faults) == len(CORPUS)
    assert len({p.read_bytes() for p in CORPUS}) == len(CORPUS)
    assert all(re.match(r"^\d\d_[a-z0-9_]+\.yaml$", p.name) for p in CORPUS)


@pytest.mark.parametrize("path", CORPUS, ids=[p.stem for p in CORPUS])
def test_swarm_check_refuses_each_malformed_file_with_one_line(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through the CLI's own entry point (in-process: 80+ interpreters would take a minute)."""
    _, fragment = header(path)
    start = time.monotonic()
    code = cli.main(["check", str(path)])
    elapsed = time.monotonic() - start
    out = capsys.readouterr()
    assert code == 2
    assert out.out == ""
    lines = out.err.splitlines()
    assert len(lines) == 1, out.err[:2000]
    line = lines[0]
    assert line.startswith(f"swarm: error: {path}: ")
    assert fragment in line
    assert "Traceback" not in line
    assert len(line) - len(str(path)) <= MAX_MESSAGE + len("swarm: error: ")
    assert elapsed < 5.0


@pytest.mark.parametrize("name", ["09_binary_garbage", "14_billion_laughs", "12_deep_nesting",
                                  "44_huge_int"])
@pytest.mark.graph
def test_the_real_cli_process_exits_2_with_one_line(name: str, domain_id: int) -> None:
    path = CORPUS_DIR / f"{name}.yaml"
    _, fragment = header(path)
    out = swarm("check", str(path), domain=domain_id, timeout=60)
    assert out.returncode == 2
    assert out.stdout == ""
    assert "Traceback" not in out.stderr
    assert len(out.stderr.splitlines()) == 1
    assert out.stderr.startswith(f"swarm: error: {path}: ") and fragment in out.stderr


MEASURE = ("import resource, sys; from bringup_scripts.cli import main; code = main(sys.argv[1:]); "
           "u = resource.getrusage(resource.RUSAGE_SELF); "
           "print(u.ru_maxrss, u.ru_utime + u.ru_stime); sys.exit(code)")


def measured_check(path: Path, domain: int) -> tuple[subprocess.CompletedProcess, float, float]:
    """``swarm check path`` in a fresh interpreter: (result, CPU time [s], peak RSS [MB]). CPU
    time rather than wall time: the machine running the tests may be loaded."""
    from swarm_ros import dds

    out = subprocess.run([sys.executable, "-c", MEASURE, "check", str(path)], cwd=REPO,
                         env=dds.environment(domain), capture_output=True, text=True, timeout=300)
    rss_kb, cpu_s = out.stdout.split()[-2:]
    return out, float(cpu_s), int(rss_kb) / 1024


@pytest.mark.graph
def test_anchor_bomb_and_huge_files_are_bounded_in_time_and_memory(tmp_path: Path,
                                                                    domain_id: int) -> None:
    """An alias bomb is never expanded; a 10 MB file is refused unread; the costliest structure
    that fits under the size limit (30-deep lists, 256 kB) still loads in a bounded time."""
    ten_mb = tmp_path / "ten_mb.yaml"
    ten_mb.write_text("# padding\n" + ("description: " + "x" * 1000 + "\n") * 10_500)
    assert ten_mb.stat().st_size > 10_000_000
    budget = topology_file.MAX_BYTES - 100
    costly = tmp_path / "costly.yaml"
    costly.write_text("robots: [" + ",".join(["[" * 30 + "]" * 30] * (budget // 61)) + "]\n")
    cases = [(CORPUS_DIR / "14_billion_laughs.yaml", "robots[0]: must be a mapping"),
             (ten_mb, "too large for a topology file"),
             (costly, "robots[0]: must be a mapping")]
    baseline, base_cpu, base_mb = measured_check(topology_file.SHIPPED / "triangle.yaml", domain_id)
    assert baseline.returncode == 0
    for path, fragment in cases:
        out, cpu, peak_mb = measured_check(path, domain_id)
        print(f"{path.name}: {cpu:.2f} s CPU, {peak_mb:.0f} MB (swarm check triangle.yaml: "
              f"{base_cpu:.2f} s, {base_mb:.0f} MB)")
        assert out.returncode == 2 and fragment in out.stderr and len(out.stderr.splitlines()) == 1
        assert cpu < base_cpu + 8.0, (path.name, cpu)  # the bomb cost 13 s before the fix
        assert peak_mb < base_mb + 150, (path.name, peak_mb, base_mb)  # expanded: gigabytes


def test_anchors_and_merge_keys_still_work(tmp_path: Path) -> None:
    """The duplicate-key check leaves YAML's own reuse alone: ``<<: *base`` then an override."""
    path = tmp_path / "anchors.yaml"
    path.write_text("""
robots:
  - {name: leader, role: leader, initial_pose: &origin [0.0, 0.0, 0.0]}
  - &follower {name: f1, role: follower, initial_pose: *origin, offset: [-0.4, 0.0],
               slip: {left: 1.2, right: 1.2}}
  - {<<: *follower, name: f2, offset: [-0.8, 0.0]}
edges: [leader -> f1, f1 -> f2]
""")
    topo = topology_file.load(path)
    assert topo.robot("f2").offset == (-0.8, 0.0) and topo.robot("f2").slip == (1.2, 1.2)


def test_a_path_the_file_system_refuses_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", "x" * 5000 + ".yaml"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "cannot read" in err and len(err) < 300


# -- Part A: fuzzing the parser ---------------------------------------------------------------

NODE_DEFAULTS = {kind: __import__("swarm_ros.params", fromlist=["x"]).node_defaults(node)
                 for kind, node in topology_file.NODE_KINDS.items()}

VALID: dict[str, Any] = {
    "name": "fuzz",
    "description": "every feature of the format",
    "duration_s": 30,
    "rate_hz": 50,
    "defaults": {"slip": {"left": 1.5, "right": 1.4},
                 "wheel": {"radius_m": 0.05, "half_track_m": 0.1, "max_wheel_speed_rad_s": 200},
                 "leader": {"k10": 10.0}, "follower": {"k1": 0.9, "offset_frame": "world"}},
    "observer": {"alpha1": 800, "mode": "delay_aware"},
    "robots": [
        {"name": "leader", "role": "leader", "initial_pose": {"x": 0.1, "y": 0.3, "theta_deg": 0},
         "controller": {"mode": "adaptive"},
         "reference": {"initial_pose": [0.1, 0.3, 0.0],
                       "profile": {"type": "triangle", "v_amp": 1.0, "w_amp": 1.0}}},
        {"name": "f1", "role": "follower", "initial_pose": [-0.2, 0.5, 0.087],
         "offset": [-0.4, 0.1], "slip": {"left": 1.2}, "controller": {"offset_frame": "leader"}},
        {"name": "f2", "role": "follower", "initial_pose": {"x": -0.1, "y": -0.3, "theta": 0.3},
         "offset": {"x": -0.8, "y": -0.3}, "driver": "external", "cmd_vel_type": "twist_stamped",
         "topics": {"odom": "driver/odom", "cmd_vel": "/f2_driver/cmd_vel"},
         "driver_timeout_s": 5},
        {"name": "f3", "role": "follower", "initial_pose": [0.1, -0.1, 0.26],
         "offset": [-0.4, -0.5], "wheel": {"radius_m": 0.06}},
    ],
    "edges": ["leader -> f1", "f1 -- f2", "f3 <- f2"],
    "formations": {"line": {"f1": [-0.4, 0.0], "f2": [-0.8, 0.0], "f3": {"x": -1.2, "y": 0.0}}},
}

WORDS = ["leader", "follower", "f1", "f2", "f9", "x", "y", "theta", "theta_deg", "left", "right",
         "name", "role", "offset", "edges", "robots", "adaptive", "paper", "world", "external",
         "twist", "twist_stamped", "leader -> f1", "f1 -- f3", "f3 -> f3", "initial", "line",
         "k1", "k10", "mode", "rate_hz", "alpha1", "neighbour_timeout_s", "odom", "cmd_vel"]
ATOMS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=10**300, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e9, 1e9),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0, 5e-324]),
    st.text(max_size=12), st.sampled_from(WORDS),
)
VALUES = st.recursive(
    ATOMS,
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.one_of(st.sampled_from(WORDS), st.text(max_size=6), st.integers()),
                      inner, max_size=4),
    max_leaves=8,
)


def locations(data: Any, path: tuple = ()) -> list[tuple]:
    """Every (key or index) path inside ``data``, the root included."""
    out = [path]
    if isinstance(data, dict):
        for k, v in data.items():
            out += locations(v, (*path, k))
    elif isinstance(data, list):
        for k, v in enumerate(data):
            out += locations(v, (*path, k))
    return out


def mutate(data: Any, draw: Any) -> Any:
    """One random mutation of ``data`` (a deep copy): drop, replace, retype, insert or repeat."""
    data = copy.deepcopy(data)
    path = draw(st.sampled_from(locations(data)))
    kind = draw(st.sampled_from(["drop", "replace", "retype", "insert", "repeat"]))
    if not path:
        return draw(VALUES) if kind in ("replace", "retype") else data
    parent = data
    for step in path[:-1]:
        parent = parent[step]
    key, value = path[-1], parent[path[-1]]
    if kind == "drop":
        del parent[key]
    elif kind == "replace":
        parent[key] = draw(VALUES)
    elif kind == "retype":
        parent[key] = draw(st.sampled_from([[value], {"x": value}, str(value), None, math.nan,
                                            True, [value, value]]))
    elif kind == "insert":
        if isinstance(value, dict):
            value[draw(st.sampled_from(WORDS) | st.text(max_size=6))] = draw(VALUES)
        elif isinstance(value, list):
            value.insert(draw(st.integers(0, len(value))), draw(VALUES))
        else:
            parent[key] = draw(VALUES)
    elif isinstance(parent, list):  # repeat: the same entry twice (a duplicate robot or edge)
        parent.append(copy.deepcopy(value))
    return data


def assert_one_line(exc: TopologyError, source: str) -> None:
    message = str(exc)
    assert "\n" not in message and "\r" not in message, message[:500]
    assert message.startswith(f"{source}: ") and len(message) - len(source) <= MAX_MESSAGE, \
        message[:500]


def assert_usable(topo: Topology) -> None:
    """What the parser accepts, the bringup can use as it is, and the numpy model uses or refuses
    in one line (what it does not simulate: sensing and link faults, external drivers)."""
    numbers = [topo.duration_s, topo.rate_hz]
    for r in topo.robots:
        numbers += [*r.initial_pose, *r.slip, r.wheel.radius_m, r.wheel.half_track_m,
                    *(r.offset or ()), r.driver_timeout_s]
        numbers += [v for _, v in r.controller if isinstance(v, float)]
    assert all(math.isfinite(v) for v in numbers)
    assert 0 < topo.rate_hz <= 1000
    plan.plan_nodes(topo)
    try:
        swarm_config(topo, NODE_DEFAULTS)
    except ModelError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(f"{topo.name}: "), str(exc)


def test_the_valid_fuzz_seed_is_valid() -> None:
    assert_usable(parse_topology(VALID, "fuzz.yaml", NODE_DEFAULTS,
                                 set_by_topology=SET_BY_TOPOLOGY))


FUZZ = settings(max_examples=400, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.data())
def test_fuzzed_topologies_parse_or_fail_with_one_line(data: st.DataObject) -> None:
    mutated = VALID
    for _ in range(data.draw(st.integers(1, 3))):
        mutated = mutate(mutated, data.draw)
    try:
        topo = parse_topology(mutated, "fuzz.yaml", NODE_DEFAULTS, set_by_topology=SET_BY_TOPOLOGY)
    except TopologyError as exc:
        assert_one_line(exc, "fuzz.yaml")
        return
    assert_usable(topo)


@settings(max_examples=200, deadline=None, database=None, derandomize=True)
@given(data=st.data())
def test_fuzzed_topology_text_loads_or_fails_with_one_line(tmp_path_factory: Any,
                                                           data: st.DataObject) -> None:
    """Byte-level damage to a valid file: cut, inserted, replaced, duplicated bytes."""
    text = bytearray(yaml.safe_dump(VALID, sort_keys=False).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(text)))
        what = data.draw(st.sampled_from(DAMAGE))
        chunk = data.draw(st.binary(min_size=1, max_size=8) | st.sampled_from(CHUNKS))
        damage(text, at, what, chunk)
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.yaml"
    path.write_bytes(bytes(text))
    try:
        topo = topology_file.load(path)
    except TopologyError as exc:
        assert_one_line(exc, str(path))
        return
    assert_usable(topo)


# -- Part B: NaN, inf and absurd values on every input topic of every node -------------------
#
# Each (node, input) case runs in a fresh interpreter (this file as a script, see the bottom):
# rclpy gets a context of its own there, a hang is caught by a watchdog instead of freezing the
# test run, and the node's log is counted at the rclpy logger.

PERIOD_NS = 20_000_000
TICKS_GOOD_BEFORE, TICKS_BAD, TICKS_GOOD_AFTER = 20, 120, 20
BAD_PER_TICK = 2
NAN, INF = math.nan, math.inf
ABSURD = (NAN, INF, -INF, 1e300, -1e300)
FAR_FUTURE_SEC, FAR_PAST_SEC = 2**31 - 1, -(2**31)
HANG_S = 20.0

# (node kind, bad input): what each node hears. sim_robot's results are in SIM_XFAIL below.
CASES = [
    ("sim_robot", "cmd_vel"), ("sim_robot", "cmd_vel_stamped"), ("sim_robot", "clock"),
    ("reference_robot", "clock"),
    ("leader_controller", "odom"), ("leader_controller", "reference"),
    ("observer_node", "leader_odom"), ("observer_node", "neighbour_estimate"),
    ("observer_node", "clock"),
    ("follower_node", "odom"), ("follower_node", "leader_estimate"),
]


def _leader_pose(t: float) -> tuple[float, float, float]:
    """A straight run at 0.5 m/s, heading 0.3 rad: what every good message describes."""
    return 0.5 * t * math.cos(0.3), 0.5 * t * math.sin(0.3), 0.3


def _set_stamp(msg: Any, sec: int, nanosec: int = 0) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def _stamp_corruptions() -> list[tuple[str, Any]]:
    return [("stamp far future", lambda m: _set_stamp(m, FAR_FUTURE_SEC)),
            ("stamp far past", lambda m: _set_stamp(m, FAR_PAST_SEC)),
            ("stamp zero", lambda m: _set_stamp(m, 0)),
            ("stamp +1e6 s", lambda m: _set_stamp(m, m.header.stamp.sec + 1_000_000,
                                                  m.header.stamp.nanosec)),
            ("nanosec not normalised", lambda m: _set_stamp(m, m.header.stamp.sec, 4_200_000_000))]


def _odometry_corruptions() -> list[tuple[str, Any]]:
    def setter(path: str, value: float) -> Any:
        def corrupt(msg: Any) -> Any:
            *parents, leaf = path.split(".")
            target = msg
            for p in parents:
                target = getattr(target, p)
            setattr(target, leaf, value)
            return msg
        return corrupt

    def quaternion(x: float, y: float, z: float, w: float, scale: float = 1.0) -> Any:
        def corrupt(msg: Any) -> Any:
            q = msg.pose.pose.orientation
            if scale != 1.0:
                x_, y_, z_, w_ = (c * scale for c in (q.x, q.y, q.z, q.w))
            else:
                x_, y_, z_, w_ = x, y, z, w
            q.x, q.y, q.z, q.w = x_, y_, z_, w_
            return msg
        return corrupt

    def covariance(msg: Any) -> Any:  # valid: nothing in the swarm reads covariance
        msg.pose.covariance = [NAN] * 36
        msg.twist.covariance = [INF] * 36
        return msg

    out = [(f"{path}={v}", setter(path, v)) for v in ABSURD for path in (
        "pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation.z",
        "pose.pose.orientation.w", "twist.twist.linear.x", "twist.twist.angular.z")]
    out += [("zero-length quaternion", quaternion(0.0, 0.0, 0.0, 0.0)),
            ("quaternion 1e-200", quaternion(0.0, 0.0, 1e-200, 1e-200)),
            ("negative quaternion (same rotation)", quaternion(0, 0, 0, 0, scale=-1.0)),
            ("quaternion scaled by 3", quaternion(0, 0, 0, 0, scale=3.0)),
            ("NaN covariance only", covariance)]
    return out + _stamp_corruptions()


def _twist_corruptions(stamped: bool) -> list[tuple[str, Any]]:
    def setter(field: str, value: float) -> Any:
        def corrupt(msg: Any) -> Any:
            twist = msg.twist if stamped else msg
            vector, component = field.split(".")
            setattr(getattr(twist, vector), component, value)
            return msg
        return corrupt

    out = [(f"{f}={v}", setter(f, v)) for v in (*ABSURD, 1.7e308, -1.7e308, 5e-324)
           for f in ("linear.x", "angular.z")]
    out += [("linear.y=nan (unused)", setter("linear.y", NAN)),
            ("angular.x=inf (unused)", setter("angular.x", INF))]
    return out + (_stamp_corruptions() if stamped else [])


def _estimate_corruptions() -> list[tuple[str, Any]]:
    def field(name: str, value: float) -> Any:
        def corrupt(msg: Any) -> Any:
            setattr(msg, name, value)
            return msg
        return corrupt

    names = ("x", "y", "theta", "v", "omega", "x_rate", "y_rate", "theta_rate", "v_rate", "omega_rate")
    out = [(f"{name}={v}", field(name, v)) for v in ABSURD for name in names]
    return out + _stamp_corruptions()


def _clock_corruptions() -> list[tuple[str, Any]]:
    from builtin_interfaces.msg import Time

    def at(sec: Any, nanosec: Any = None) -> Any:
        def make(now_ns: int) -> Any:
            s = sec(now_ns) if callable(sec) else sec
            n = nanosec if nanosec is not None else 0
            return Time(sec=int(s), nanosec=int(n))
        return make

    return [("far future", at(FAR_FUTURE_SEC)), ("far past", at(FAR_PAST_SEC)),
            ("jump +1e6 s", at(lambda t: t // 10**9 + 1_000_000)),
            ("jump +11 s", at(lambda t: t // 10**9 + 11)),
            ("nanosec not normalised", at(lambda t: t // 10**9, 4_200_000_000)),
            ("back to zero", at(0))]


ABSURD_OUTPUT = 1e6  # no pose, speed, error or slip the nodes publish comes near this


def non_finite_fields(msg: Any, prefix: str = "") -> list[str]:
    """Every float field of a ROS message (recursively, arrays included) that is not finite, or
    absurd (beyond +-ABSURD_OUTPUT: a finite 1e9 m/s command is no better than NaN)."""
    import array

    import numpy as np

    def bad_number(x: Any) -> bool:
        return isinstance(x, (float, np.floating)) and not abs(float(x)) <= ABSURD_OUTPUT

    bad = []
    for name in msg.get_fields_and_field_types():
        value, path = getattr(msg, name), f"{prefix}{name}"
        if isinstance(value, float):
            if bad_number(value):
                bad.append(f"{path}={value}")
        elif hasattr(value, "get_fields_and_field_types"):
            bad += non_finite_fields(value, path + ".")
        elif isinstance(value, (list, tuple, array.array, np.ndarray)):
            for i, item in enumerate(value):
                if bad_number(item):
                    bad.append(f"{path}[{i}]={item}")
                elif hasattr(item, "get_fields_and_field_types"):
                    bad += non_finite_fields(item, f"{path}[{i}].")
    return bad


def harness(kind: str, case: str) -> dict[str, Any]:
    """Start node ``kind`` alone, feed it good messages with bad ones interleaved on input
    ``case``, and report what it published and logged. Runs in its own interpreter."""
    import os
    import threading

    import rclpy
    from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

    from formation_core.observer import from_leader_state
    from swarm_ros import convert, qos

    progress: dict[str, Any] = {"t": time.monotonic(), "doing": "start"}

    def watchdog() -> None:
        while True:
            time.sleep(1.0)
            if time.monotonic() - progress["t"] > HANG_S:
                print(json_line({"hung": True, "doing": progress["doing"]}), flush=True)
                os._exit(3)

    threading.Thread(target=watchdog, daemon=True).start()

    sim_time = Parameter("use_sim_time", value=True)
    make: Any
    if kind == "sim_robot":
        from sim_robot.node import SimRobot as make  # noqa: N813
        ns, params = "r1", [Parameter("cmd_vel_stamped", value=case == "cmd_vel_stamped")]
        outputs = {"/r1/odom": Odometry, "/r1/wheel_odom": Odometry, "/r1/slip_true": Vector3Stamped}
    elif kind == "reference_robot":
        from leader_controller.reference_node import ReferenceRobot as make  # noqa: N813
        ns, params = "leader", []
        outputs = {"/leader/reference": Odometry}
    elif kind == "leader_controller":
        from leader_controller.node import LeaderController as make  # noqa: N813
        # the odometry here is scripted, not a plant: it moves at 0.5 m/s whatever the leader
        # commands, which the slip identifier would rightly read as slip (here, no plant: off)
        ns, params = "leader", [sim_time, Parameter("identification_gain", value=0.0)]
        outputs = {"/leader/cmd_vel": Twist, "/leader/slip_estimate": Vector3Stamped,
                   "/leader/tracking_error": Vector3Stamped}
    elif kind == "observer_node":
        from observer_node.node import ObserverNode as make  # noqa: N813
        ns = "f1"
        params = [Parameter("neighbours", value=["f3"]), Parameter("leader", value="leader")]
        outputs = {"/f1/leader_estimate": LeaderEstimateMsg}
    else:
        from follower_node.node import FollowerNode as make  # noqa: N813
        ns = "f1"
        params = [sim_time, Parameter("offset_x_m", value=-0.4), Parameter("offset_y_m", value=0.1)]
        outputs = {"/f1/cmd_vel": Twist, "/f1/slip_estimate": Vector3Stamped,
                   "/f1/formation_error": Vector3Stamped, "/f1/formation_offset": Vector3Stamped}

    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = make(namespace=ns, context=context, parameter_overrides=params)
    feeder = rclpy.create_node("bad_input_feeder", context=context)
    received: dict[str, list[Any]] = {topic: [] for topic in outputs}
    for topic, msg_type in outputs.items():
        feeder.create_subscription(msg_type, topic, received[topic].append, 1000)
    clock = feeder.create_publisher(Clock, "/clock", qos.CLOCK_PUBLISHER)

    # good messages of tick t, per input topic: (topic, type, factory(t_ns) -> message)
    def odom_of(pose: tuple[float, float, float], child: str) -> Any:
        return lambda t_ns: convert.odometry(t_ns, pose_at(pose, t_ns), 0.5, 0.0, "world", child)

    def pose_at(offset: tuple[float, float, float], t_ns: int) -> tuple[float, float, float]:
        x, y, th = _leader_pose(t_ns / 1e9)
        return x + offset[0], y + offset[1], th + offset[2]

    def estimate_of(offset: tuple[float, float, float]) -> Any:
        return lambda t_ns: convert.leader_estimate_msg(
            from_leader_state(t_ns / 1e9, pose_at(offset, t_ns), 0.5, 0.0), "world")

    inputs: dict[str, tuple[str, Any, Any]] = {}
    if kind == "sim_robot":
        cmd_type = TwistStamped if case == "cmd_vel_stamped" else Twist
        inputs["cmd_vel_stamped" if cmd_type is TwistStamped else "cmd_vel"] = (
            "/r1/cmd_vel", cmd_type, lambda t_ns: convert.twist(0.5, 0.2, cmd_type is TwistStamped,
                                                                 t_ns))
    elif kind == "leader_controller":
        inputs["reference"] = ("/leader/reference", Odometry, odom_of((0, 0, 0), "leader/reference"))
        inputs["odom"] = ("/leader/odom", Odometry, odom_of((0.05, -0.03, 0.02), "leader/base_link"))
    elif kind == "observer_node":
        inputs["leader_odom"] = ("/leader/odom", Odometry, odom_of((0, 0, 0), "leader/base_link"))
        inputs["neighbour_estimate"] = ("/f3/leader_estimate", LeaderEstimateMsg,
                                        estimate_of((0.01, 0.0, 0.0)))
    elif kind == "follower_node":
        inputs["leader_estimate"] = ("/f1/leader_estimate", LeaderEstimateMsg,
                                     estimate_of((0, 0, 0)))
        inputs["odom"] = ("/f1/odom", Odometry, odom_of((-0.37, 0.08, 0.05), "f1/base_link"))
    pubs = {name: feeder.create_publisher(msg_type, topic, qos.STATE)
            for name, (topic, msg_type, _) in inputs.items()}
    corruptions: list[tuple[str, Any]] = {
        "clock": [], "cmd_vel": _twist_corruptions(False), "cmd_vel_stamped": _twist_corruptions(True),
        "odom": _odometry_corruptions(), "reference": _odometry_corruptions(),
        "leader_odom": _odometry_corruptions(), "neighbour_estimate": _estimate_corruptions(),
        "leader_estimate": _estimate_corruptions(),
    }[case]
    clock_corruptions = _clock_corruptions() if case == "clock" else []

    for node_ in (node, feeder):
        executor.add_node(node_)
    labels: list[str] = []
    try:
        deadline = time.monotonic() + 30
        waiting = [*pubs.values(), clock]
        while (any(p.get_subscription_count() == 0 for p in waiting)
               or any(feeder.count_publishers(t) == 0 for t in outputs)):
            assert time.monotonic() < deadline, "the node never matched its topics"
            executor.spin_once(timeout_sec=0.05)

        def spin() -> None:
            for _ in range(6):
                executor.spin_once(timeout_sec=0.002)

        total = TICKS_GOOD_BEFORE + TICKS_BAD + TICKS_GOOD_AFTER
        final_from: dict[str, int] = {}
        bad = 0
        start = time.monotonic()
        for k in range(total):
            t_ns = k * PERIOD_NS
            in_bad_phase = TICKS_GOOD_BEFORE <= k < TICKS_GOOD_BEFORE + TICKS_BAD
            if k == TICKS_GOOD_BEFORE + TICKS_BAD:
                final_from = {topic: len(msgs) for topic, msgs in received.items()}
            progress.update(t=time.monotonic(), doing=f"tick {k}")
            clock.publish(Clock(clock=convert.to_stamp(t_ns)))
            sent: list[str] = []  # the bad messages of this tick, to name what hung a node
            if in_bad_phase and clock_corruptions:
                for _ in range(BAD_PER_TICK):
                    label, make_stamp = clock_corruptions[bad % len(clock_corruptions)]
                    clock.publish(Clock(clock=make_stamp(t_ns)))
                    sent.append(f"clock {label}")
                    bad += 1
            progress["doing"] = f"tick {k}: {sent}"
            spin()
            for name, (_, _, good) in inputs.items():
                corrupting = in_bad_phase and name == case
                n, j = len(corruptions), k - TICKS_GOOD_BEFORE
                # a corrupted copy of this tick's message just before the good one and another just
                # after it (same stamp): over n ticks every corruption comes on both sides
                for side in ("before", "after"):
                    if side == "after":
                        pubs[name].publish(good(t_ns))
                    if not corrupting:
                        continue
                    label, corrupt = corruptions[(j + (n // 2 if side == "after" else 0)) % n]
                    pubs[name].publish(corrupt(good(t_ns)))
                    sent.append(f"{case} {label} [{side} the good one]")
                    bad += 1
            progress["doing"] = f"tick {k}: {sent}"
            labels += [label.split(" [")[0] for label in sent]
            spin()
        clock.publish(Clock(clock=convert.to_stamp(total * PERIOD_NS)))
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        last_tick_ns = (total - 1) * PERIOD_NS
        result = {"kind": kind, "case": case, "hung": False, "bad_sent": bad,
                  "wall_s": time.monotonic() - start, "logger": node.get_logger().name,
                  "labels": sorted(set(labels)),
                  "outputs": {t: len(m) for t, m in received.items()},
                  "final": {t: len(m) - final_from.get(t, 0) for t, m in received.items()},
                  "nonfinite": sorted({f"{t}: {f}" for t, msgs in received.items()
                                       for m in msgs for f in non_finite_fields(m)})[:20],
                  "liveness": _liveness(kind, received, final_from, last_tick_ns),
                  "rejected_commands": getattr(node, "rejected_commands", None)}
        return result
    finally:
        progress.update(t=time.monotonic() + 1e6)  # teardown is not watched
        executor.shutdown()
        node.destroy_node()
        feeder.destroy_node()
        rclpy.try_shutdown(context=context)


def _liveness(kind: str, received: dict[str, list[Any]], final_from: dict[str, int],
              last_tick_ns: int) -> dict[str, Any]:
    """What the node did in the last, all-good ticks: the proof that it is still working."""
    from swarm_ros import convert

    def final(topic: str) -> list[Any]:
        return received[topic][final_from.get(topic, 0):]

    def last_stamp(topic: str) -> int | None:
        msgs = final(topic)
        return convert.stamp_ns(msgs[-1].header.stamp) if msgs else None

    if kind == "sim_robot":
        xs = [m.pose.pose.position.x for m in final("/r1/odom")]
        return {"odom stamped at the last tick": (last_stamp("/r1/odom") or -1) >= last_tick_ns,
                "moving": len(xs) > 1 and all(map(math.isfinite, xs)) and xs[-1] != xs[0]}
    if kind == "reference_robot":
        return {"reference stamped at the last tick": (last_stamp("/leader/reference") or -1)
                >= last_tick_ns}
    if kind == "observer_node":
        msgs = final("/f1/leader_estimate")
        return {"estimates in the last ticks": len(msgs) >= 10,
                "all valid estimates": bool(msgs) and all(m.valid for m in msgs),
                "stamped at the last tick": (last_stamp("/f1/leader_estimate") or -1)
                >= last_tick_ns}
    robot = "leader" if kind == "leader_controller" else "f1"
    commands = final(f"/{robot}/cmd_vel")
    return {"commands in the last ticks": len(commands) >= 10,
            "last command drives": bool(commands) and abs(commands[-1].linear.x) > 0.1,
            "slip_estimate at the last odometry": last_stamp(f"/{robot}/slip_estimate")
            == last_tick_ns}


def json_line(data: dict[str, Any]) -> str:
    import json

    return "RESULT " + json.dumps(data)


def run_harness(kind: str, case: str, domain: int) -> dict[str, Any]:
    import json

    from swarm_ros import dds

    proc = subprocess.run([sys.executable, __file__, kind, case, str(domain)], cwd=REPO,
                          env=dds.environment(domain), capture_output=True, text=True, timeout=300)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert lines, f"no result (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    result = json.loads(lines[-1][len("RESULT "):])
    if not result["hung"]:  # rcutils writes "[WARN] [<time>] [<logger>]: <message>" to stderr
        said = re.compile(r"^\[(WARN|ERROR|FATAL)\] \[[0-9.]+\] \[" + re.escape(result["logger"])
                          + r"\]: (.*)$")
        result["warnings"] = [m[2] for m in map(said.match, proc.stderr.splitlines()) if m]
    return result


def test_odometry_without_a_direction_has_no_heading() -> None:
    """A zero-length or non-finite quaternion gives theta NaN (so every node refuses it); a scaled
    or negated one is the rotation it stands for; a unit one is used bit for bit."""
    from formation_core.angles import quaternion_from_yaw, yaw_from_quaternion
    from swarm_ros import convert

    msg = convert.odometry(20_000_000, (1.0, 2.0, 0.7), 0.5, 0.1, "world", "r/base_link")
    q = msg.pose.pose.orientation
    assert convert.odometry_state(msg)[1][2] == yaw_from_quaternion(q.z, q.w, q.x, q.y)
    for scale in (3.0, -1.0, 1e-3):
        q.x, q.y, q.z, q.w = (scale * c for c in quaternion_from_yaw(0.7))
        assert convert.odometry_state(msg)[1][2] == pytest.approx(0.7, abs=1e-12)
    for bad in ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1e-200, 1e-200), (0.0, 0.0, NAN, 1.0),
                (0.0, 0.0, 1e300, 1e300)):
        q.x, q.y, q.z, q.w = bad
        assert math.isnan(convert.odometry_state(msg)[1][2])


def test_stamps_and_clock_ticks_that_cannot_be_the_swarms_time() -> None:
    from builtin_interfaces.msg import Time

    from swarm_ros import convert

    assert convert.stamp_problem(Time(sec=3, nanosec=5)) is None
    assert "invalid stamp" in str(convert.stamp_problem(Time(sec=-1)))
    assert "invalid stamp" in str(convert.stamp_problem(Time(sec=3, nanosec=1_000_000_000)))
    assert convert.stamp_problem(Time(sec=12), now_ns=2 * 10**9) is None
    assert "ahead of the clock" in str(convert.stamp_problem(Time(sec=13), now_ns=2 * 10**9))
    assert convert.clock_problem(Time(sec=1), last_ns=0) is None
    assert "jumped" in str(convert.clock_problem(Time(sec=2, nanosec=1), last_ns=10**9 - 1))
    assert convert.clock_problem(Time(sec=0), last_ns=5 * 10**9) is None  # backwards: not a jump
    assert convert.clock_problem(Time(sec=13), last_ns=-1) is None  # a first tick (a restart)
    assert convert.all_plausible(1e6, -1e6, [0.0, 3.0]) and not convert.all_plausible(1.0, 1e7)
    assert not convert.all_plausible([0.0, NAN]) and not convert.all_plausible(-INF)


SIM_XFAIL: dict[str, str] = {}  # every node passes every case


def _case_param(kind: str, case: str) -> Any:
    marks = []
    if kind == "sim_robot" and case in SIM_XFAIL:
        marks.append(pytest.mark.xfail(strict=True, reason=SIM_XFAIL[case]))
    return pytest.param(kind, case, marks=marks, id=f"{kind}-{case}")


@pytest.mark.graph
@pytest.mark.parametrize("kind,case", [_case_param(k, c) for k, c in CASES])
def test_bad_messages_on_every_input_never_crash_or_leak_non_finite_values(
    kind: str, case: str, domain_id: int
) -> None:
    result = run_harness(kind, case, domain_id)
    print(f"{kind} {case}: {result['bad_sent']} bad messages ({len(result['labels'])} kinds), "
          f"outputs {result['outputs']}, {len(result['warnings'])} warnings: {result['warnings']}")
    assert not result["hung"], f"the node hung on: {result['doing']}"
    assert result["bad_sent"] >= 200
    assert result["nonfinite"] == [], "published non-finite or absurd values"
    assert all(result["liveness"].values()), result["liveness"]
    # it says so, throttled: one line per 5 s of wall time at most (the runs take 10-30 s)
    assert 1 <= len(result["warnings"]) <= 2 + result["wall_s"] / 5.0, result["warnings"]


if __name__ == "__main__":  # one harness case: python tests/test_bad_input.py KIND CASE DOMAIN
    from swarm_ros import dds as _dds

    _dds.configure(int(sys.argv[3]))  # importing conftest picked a domain of its own
    print(json_line(harness(sys.argv[1], sys.argv[2])), flush=True)


def test_swarm_check_on_mutated_shipped_topologies_never_crashes(tmp_path: Path) -> None:
    """Issue 26 item 5: 200 mutants of the shipped topologies (the long run is
    ``swarm bench fuzz``): every one refused in one line or valid, none slow."""
    from bringup_scripts.bench import fuzz

    outcomes = []
    for name, text in fuzz.mutants(seed=26, per_file=25):
        path = tmp_path / name
        path.write_bytes(text)
        outcome, seconds, said = fuzz.check_one(path, cli.main)
        assert outcome != "crash", (name, said)
        assert seconds < 5.0, (name, seconds)
        outcomes.append(outcome)
    assert outcomes.count("refused") > 100 and outcomes.count("valid") > 0


def test_a_5000_robot_swarm_is_checked_without_its_dense_eigensolve(tmp_path: Path) -> None:
    """A valid 5000-robot chain took 41 s to check, 33 s of it in np.linalg.eigvals: past 400
    followers the spectrum is skipped with a line (reachability already makes H stable)."""
    lines = ["name: chain", "robots:", " - {name: l, role: leader, initial_pose: [0, 0, 0]}",
             " - &f {name: f1, role: follower, initial_pose: [0, 0, 0], offset: [-1, 0]}"]
    lines += [f" - {{<<: *f, name: f{i}}}" for i in range(2, 5000)]
    lines += ["edges:", " - l -> f1"] + [f" - f{i} -> f{i + 1}" for i in range(1, 4999)]
    path = tmp_path / "chain.yaml"
    path.write_text("\n".join(lines) + "\n")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["check", str(path)]) == 0
    assert "eigenvalues of H not computed for 4999 followers" in out.getvalue()
    assert "4999 hop(s)" in out.getvalue()
