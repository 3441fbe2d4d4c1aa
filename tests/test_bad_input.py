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

from bringup_scripts import cli, plan, topology_file
from formation_core.swarm_model import config_from_topology
from formation_core.topology import Topology, TopologyError, parse_topology

CORPUS_DIR = REPO / "tests" / "data" / "malformed"
CORPUS = sorted(CORPUS_DIR.glob("*.yaml"))
HEADER = re.compile(rb"^# (?P<fault>.+) -> expect: (?P<fragment>.+)$")
MAX_MESSAGE = 400  # characters of one error line, the file's path included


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
    assert len(line) <= MAX_MESSAGE + len("swarm: error: ")
    assert elapsed < 5.0


@pytest.mark.parametrize("name", ["09_binary_garbage", "14_billion_laughs", "12_deep_nesting",
                                  "44_huge_int"])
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
           "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(code)")


def measured_check(path: Path, domain: int) -> tuple[subprocess.CompletedProcess, float, float]:
    """``swarm check path`` in a fresh interpreter: (result, wall time [s], peak RSS [MB])."""
    from swarm_ros import dds

    start = time.monotonic()
    out = subprocess.run([sys.executable, "-c", MEASURE, "check", str(path)], cwd=REPO,
                         env=dds.environment(domain), capture_output=True, text=True, timeout=120)
    return out, time.monotonic() - start, int(out.stdout.split()[-1]) / 1024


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
    baseline, _, base_mb = measured_check(topology_file.SHIPPED / "triangle.yaml", domain_id)
    assert baseline.returncode == 0
    for path, fragment in cases:
        out, wall, peak_mb = measured_check(path, domain_id)
        assert out.returncode == 2 and fragment in out.stderr and len(out.stderr.splitlines()) == 1
        assert wall < 30.0, (path.name, wall)  # about 0.5 s, 2 s for `costly`, on an idle machine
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
    "observer": {"alpha1": 800, "delay_aware": True},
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
    assert message.startswith(f"{source}: ") and len(message) <= MAX_MESSAGE, message[:500]


def assert_usable(topo: Topology) -> None:
    """What the parser accepts, the bringup and the numpy model can use as it is."""
    numbers = [topo.duration_s, topo.rate_hz]
    for r in topo.robots:
        numbers += [*r.initial_pose, *r.slip, r.wheel.radius_m, r.wheel.half_track_m,
                    *(r.offset or ()), r.driver_timeout_s]
        numbers += [v for _, v in r.controller if isinstance(v, float)]
    assert all(math.isfinite(v) for v in numbers)
    assert 0 < topo.rate_hz <= 1000
    plan.plan_nodes(topo)
    config_from_topology(topo, NODE_DEFAULTS)


def test_the_valid_fuzz_seed_is_valid() -> None:
    assert_usable(parse_topology(VALID, "fuzz.yaml", NODE_DEFAULTS))


FUZZ = settings(max_examples=400, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.data())
def test_fuzzed_topologies_parse_or_fail_with_one_line(data: st.DataObject) -> None:
    mutated = VALID
    for _ in range(data.draw(st.integers(1, 3))):
        mutated = mutate(mutated, data.draw)
    try:
        topo = parse_topology(mutated, "fuzz.yaml", NODE_DEFAULTS)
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
        what = data.draw(st.sampled_from(["cut", "insert", "replace", "repeat"]))
        chunk = data.draw(st.binary(min_size=1, max_size=8) | st.sampled_from(
            [b"\t", b"\n", b"  ", b": ", b"- ", b"[", b"{", b"&a ", b"*a", b".nan", b"\xff", b"\x00",
             b"---\n", b"<<: ", b"!!python/object ", b"'", b'"']))
        if what == "cut":
            del text[at:at + len(chunk)]
        elif what == "insert":
            text[at:at] = chunk
        elif what == "replace":
            text[at:at + len(chunk)] = chunk
        else:
            text[at:at] = text[at:at + 40]
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.yaml"
    path.write_bytes(bytes(text))
    try:
        topo = topology_file.load(path)
    except TopologyError as exc:
        assert_one_line(exc, str(path))
        return
    assert_usable(topo)
