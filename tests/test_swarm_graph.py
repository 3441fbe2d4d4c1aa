"""The paper's swarm through the real ROS graph, judged from its bags (issue: observers and
formation controllers over neighbour topics)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, swarm

from bringup_scripts.bringup import topology_file
from bringup_scripts.report.metrics import load_series
from bringup_scripts.testing import SwarmBag, check_give_ups
from swarm_ros import dds

pytestmark = pytest.mark.graph


def run_json(topology: str | Path, duration: float, out: Path, name: str, domain: int) -> dict:
    """A lockstep run (reproducible, never behind) and its metrics from the bag."""
    proc = swarm("run", str(topology), "--duration", str(duration), "--out", str(out), "--name",
                 name, "--json", "--quiet", "--lockstep", domain=domain)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.xdist_group("fresh_triangle")
def test_triangle_converges_observers_and_formation(fresh_triangle: Path) -> None:
    """triangle.yaml, 20 s in lockstep: the run tests/test_golden.py holds to its golden bag (one
    run for both, tests/conftest.py; the users' swarm_run fixture is test_other_shapes_converge's)."""
    run = SwarmBag(fresh_triangle)
    check_give_ups(run)
    m = run.metrics
    print(json.dumps({k: m[k] for k in ("formation_rmse_m", "formation_rmse_after_10s_m",
                                        "follower_rmse_m", "observer_error")}, indent=1))
    assert m["followers"] == ["f1", "f2", "f3"]
    for f, obs in m["observer_error"].items():
        assert obs["position_m_rms_after_2s"] <= 0.03, f
        assert obs["v_m_s_rms_after_2s"] <= 0.03, f
        assert obs["omega_rad_s_rms_after_2s"] <= 0.03, f
    assert m["formation_rmse_after_10s_m"] <= 0.05
    for f in ("f1", "f2", "f3"):
        assert run.formation_error(f, after=10).max() < 0.05  # every sample, not only the RMS
        # the followers' slip estimates found the true 1.5
        assert run.slip_estimate(f) == pytest.approx((1.5, 1.5), rel=0.05)


@pytest.mark.parametrize("name", ["rectangle", "pentagon", "wedge8"])
def test_other_shapes_converge(swarm_run, name: str) -> None:
    # 15 s: every follower of the three is within 5 cm of its slot from 3.2 s on; over 10-15 s
    # the worst is 0.012 m (the same as over 15-20 s of a 20 s run) against the 0.05 m bound
    run = swarm_run(f"{name}.yaml", duration=15)
    m = run.metrics
    print(name, "formation RMSE after 10 s:", m["formation_rmse_after_10s_m"],
          "observer v RMS:", {f: round(o["v_m_s_rms_after_2s"], 4)
                              for f, o in m["observer_error"].items()})
    assert len(m["followers"]) == len(topology_file.load(f"{name}.yaml").followers)
    assert m["formation_rmse_after_10s_m"] <= 0.05
    for f in m["followers"]:  # every follower spends its last 5 s within 5 cm of its slot
        worst = run.formation_error(f, after=10).max()
        assert worst < 0.05, f"{f} strays {worst:.3f} m from its slot after 10 s"


def test_adaptive_beats_fixed_at_severe_slip(tmp_path: Path, domain_id: int) -> None:
    from bringup_scripts.report.tables import variant

    source = topology_file.resolve("triangle.yaml")
    results = {}
    for mode in ("adaptive", "fixed"):
        path = tmp_path / f"severe_{mode}.yaml"
        path.write_text(yaml.safe_dump(variant(source, (1.7, 2.0), mode)))
        results[mode] = run_json(path, 20, tmp_path, f"severe_{mode}", domain_id)
    adaptive, fixed = (results[m]["formation_rmse_after_10s_m"] for m in ("adaptive", "fixed"))
    print(f"severe slip, formation RMSE after 10 s: adaptive {adaptive:.4f} m, fixed {fixed:.4f} m")
    assert adaptive < 0.5 * fixed
    assert results["adaptive"]["leader_rmse_m"] < results["fixed"]["leader_rmse_m"]


# a reader discovered before its participant's node names: a partial view, polled again
UNKNOWN = "_NODE_NAME_UNKNOWN_"


def _graph_of(domain: int, complete: Callable[[dict[str, set[str]]], bool],
              deadline_s: float = 20.0) -> dict[str, set[str]]:
    """Topics each /<robot>/observer_node subscribes to, read from the live ROS graph, polled
    until ``complete`` holds for the view or ``deadline_s`` passes: discovery reports endpoints
    one by one, so an early view can lack some that exist. The last view is returned either way
    and the caller's assertions say what is wrong with it."""
    import rclpy
    from rclpy.context import Context

    dds.configure(domain)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("graph_probe", context=context)
    try:
        deadline = time.monotonic() + deadline_s
        wanted = {"/f1", "/f2", "/f3"}
        while True:
            found = {ns for name, ns in node.get_node_names_and_namespaces()
                     if name == "observer_node"}
            subs = {ns: {t for t, _ in node.get_subscriber_names_and_types_by_node(
                "observer_node", ns)} for ns in found & wanted}

            def subscribers(topic: str) -> set[str]:
                return {f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                        for i in node.get_subscriptions_info_by_topic(topic)}

            graph = {**subs, "leader_odom": subscribers("/leader/odom"),
                     "clock": subscribers("/clock")}
            if found >= wanted and complete(graph):
                return graph
            if time.monotonic() > deadline:
                assert found >= wanted, f"observers not in the graph: {found}"
                return graph
            time.sleep(0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_observers_subscribe_to_exactly_their_in_neighbours(tmp_path: Path, domain_id: int) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--duration", "15",
         "--out", str(tmp_path), "--name", "probe", "--quiet"],
        env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    topo = topology_file.load("triangle.yaml")
    expected = {f"/{f}": {f"/{j}/leader_estimate" for j in topo.in_neighbours(f)}
                | ({"/leader/odom"} if topo.pinned(f) else set()) for f in ("f1", "f2", "f3")}
    try:
        graph = _graph_of(domain_id, lambda g: all(g.get(f) == e for f, e in expected.items())
                          and len(g["clock"]) >= 2 and not any(
                              UNKNOWN in n for names in g.values() for n in names))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    for f, subscribed in expected.items():
        assert graph[f] == subscribed, f
    observers = {n for n in graph["leader_odom"] if n.endswith("/observer_node")}
    assert observers == {"/f1/observer_node"}  # only the pinned follower reads the leader
    # every node of the swarm's host hears /clock through its one clock hub (swarm_ros/ticks.py);
    # the supervisor's recorder records it
    hubs = {n for n in graph["clock"] if n.startswith("/clock_hub_")}
    assert len(hubs) == 1 and graph["clock"] - hubs == {"/swarm_recorder"}, graph["clock"]


def test_no_follower_but_a_pinned_one_hears_the_leader(tmp_path: Path, domain_id: int) -> None:
    """Every node of every follower (observer, controller, safety filter), read from the live
    graph of crossing.yaml (the filters on): only the pinned follower's observer subscribes to a
    topic of the leader; the filters know the leader through their own observer's estimate."""
    import rclpy
    from rclpy.context import Context

    topo = topology_file.load("crossing.yaml")
    followers = [r.name for r in topo.followers]
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "crossing.yaml", "--duration", "15",
         "--out", str(tmp_path), "--name", "probe", "--quiet"],
        env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    dds.configure(domain_id)
    context = Context()
    rclpy.init(context=context)
    probe = rclpy.create_node("graph_probe", context=context)
    kinds = ("observer_node", "follower_node", "safety_filter")
    try:
        deadline = time.monotonic() + 20.0
        while True:
            found = {(name, ns) for name, ns in probe.get_node_names_and_namespaces()
                     if name in kinds and ns.strip("/") in followers}
            subs = {(name, ns): {t for t, _ in probe.get_subscriber_names_and_types_by_node(name, ns)}
                    for name, ns in found}
            # discovery is complete once every filter's readers of the other followers' odometry
            # show (its own robot's leader_estimate is fed in-process: no DDS reader to see)
            filters_seen = all(
                {f"/{j}/odom" for j in followers if j != f}
                <= subs.get(("safety_filter", f"/{f}"), set()) for f in followers)
            if (len(found) == len(kinds) * len(followers) and filters_seen) \
                    or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    finally:
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert len(found) == len(kinds) * len(followers), sorted(found)
    assert filters_seen, subs
    hearing_the_leader = {(name, ns) for (name, ns), topics in subs.items()
                          if any(t.startswith(f"/{topo.leader.name}/") for t in topics)}
    pinned = {f for f in followers if topo.pinned(f)}
    assert hearing_the_leader == {("observer_node", f"/{f}") for f in pinned}, hearing_the_leader


SWITCH_AT_S = 15.0


def test_formation_switch_at_runtime_reconverges(tmp_path: Path, domain_id: int) -> None:
    """``--formation line@15`` in lockstep: the followers' parameters change at exactly t = 15 s
    (the clock holds until each has answered), then the swarm re-converges to the new slots."""
    proc = swarm("run", "triangle.yaml", "--duration", "32", "--lockstep", "--formation",
                 f"line@{SWITCH_AT_S:g}", "--out", str(tmp_path), "--name", "switch", "--json",
                 domain=domain_id)
    assert proc.returncode == 0, proc.stderr
    assert f"swarm: formation line from t = {SWITCH_AT_S:.2f} s, taken by every follower" \
        in proc.stderr
    series = load_series(tmp_path / "switch")
    lodom = series["/leader/odom"]
    line = topology_file.load("triangle.yaml").formation("line")
    for f in ("f1", "f2", "f3"):
        off = series[f"/{f}/formation_offset"]
        changed = np.flatnonzero(np.all(np.abs(off[:, 1:3] - line[f]) < 1e-9, axis=1))
        assert changed.size, f"{f} never took the line offset"
        # at the tick asked for, on every machine: the first tick after the parameters changed
        assert off[changed[0], 0] == pytest.approx(SWITCH_AT_S, abs=1e-6), f
        np.testing.assert_allclose(off[changed[0]:, 1:3], [line[f]] * (len(off) - changed[0]))
    for f in ("f1", "f2", "f3"):
        odom, off = series[f"/{f}/odom"], series[f"/{f}/formation_offset"]
        t = odom[:, 0]
        lead = np.column_stack([np.interp(t, lodom[:, 0], lodom[:, c]) for c in (1, 2)])
        slot = np.column_stack([np.interp(t, off[:, 0], off[:, c]) for c in (1, 2)])
        err = np.hypot(*(lead + slot - odom[:, 1:3]).T)
        before = err[(t >= 10.0) & (t < SWITCH_AT_S)]
        after = err[t >= SWITCH_AT_S + 15.0]
        assert np.sqrt(np.mean(before**2)) <= 0.05, f"{f} before the switch"
        assert np.sqrt(np.mean(after**2)) <= 0.05, f"{f} after the switch"
        jump = np.hypot(*(np.asarray(line[f]) - off[0, 1:3]))  # how far the slot moved
        assert err[(t > SWITCH_AT_S) & (t < SWITCH_AT_S + 1.0)].max() > 0.8 * jump


def test_formation_needs_lockstep_and_a_known_shape(tmp_path: Path, domain_id: int) -> None:
    for extra, said in ((["--formation", "line@5"], "needs --lockstep"),
                        (["--lockstep", "--formation", "hexagon@5"], "unknown formation 'hexagon'")):
        proc = swarm("run", "triangle.yaml", "--duration", "1", *extra, "--out", str(tmp_path),
                     domain=domain_id)
        assert proc.returncode == 2, proc.stderr
        assert said in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_swarm_formation_switches_a_running_swarm(tmp_path: Path, domain_id: int) -> None:
    """``swarm formation`` from another process, on a running swarm (the switch lands when its
    services answer: the re-convergence itself is judged above, at a tick chosen in advance)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--duration", "600",
         "--lockstep", "--speed", "2", "--out", str(tmp_path), "--name", "live"],
        env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 90
        for line in proc.stderr:
            if "t =" in line and float(line.split("t =")[1].split()[0]) >= 2.0:
                break
            assert time.monotonic() < deadline, "the run never started"
        switched = swarm("formation", "line", "--topology", "triangle.yaml", domain=domain_id,
                         timeout=60)
        assert switched.returncode == 0, switched.stderr
        assert switched.stdout.count(": ok") == 3
        time.sleep(0.5)  # a few ticks with the new offsets
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, rest[-2000:]  # what the run said last, if it said why
    series = load_series(tmp_path / "live")
    line = topology_file.load("triangle.yaml").formation("line")
    for f in ("f1", "f2", "f3"):
        off = series[f"/{f}/formation_offset"]
        assert np.any(np.all(np.abs(off[:, 1:3] - line[f]) < 1e-9, axis=1)), f
        assert not np.allclose(off[0, 1:3], line[f])  # it did change


def test_swarm_check_prints_the_graph_and_h(domain_id: int) -> None:
    out = swarm("check", "rectangle.yaml", domain=domain_id, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "f1     hears leader (pinned), f2, f3" in out.stdout
    assert "eigenvalues of H" in out.stdout and "(positive definite)" in out.stdout


def test_swarm_check_rejects_an_unreachable_follower(tmp_path: Path, domain_id: int) -> None:
    text = topology_file.resolve("triangle.yaml").read_text().replace("  - leader -> f1\n", "")
    path = tmp_path / "cut.yaml"
    path.write_text(text)
    out = swarm("check", str(path), domain=domain_id, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == (f"swarm: error: {path}: edges: no directed path from the leader "
                                  f"'leader' to f1, f2, f3 (got 3 edges)")


@pytest.mark.xdist_group("fresh_triangle")
def test_lockstep_reproduces_the_numpy_model_exactly(fresh_triangle: Path) -> None:
    """Through the full graph in lockstep, every pose equals the reference model's: the first
    10 s of the 20 s triangle run of tests/conftest.py (lockstep: the same ticks as a 10 s run)."""
    from formation_core.swarm_model import simulate_swarm
    from swarm_ros.params import node_defaults, swarm_config

    m = SwarmBag(fresh_triangle).metrics
    topo = topology_file.load("triangle.yaml")
    defaults = {"leader": node_defaults("leader_controller"),
                "follower": node_defaults("follower_node"),
                "observer": node_defaults("observer_node")}
    model = simulate_swarm(swarm_config(topo, defaults), 10.0)
    series = load_series(fresh_triangle)
    series = {t: series[t][series[t][:, 0] <= 10.0 + 1e-9] for t in
              [f"/{name}/odom" for name in model.names] + ["/f3/leader_estimate"]}
    for k, name in enumerate(model.names):
        odom = series[f"/{name}/odom"]
        assert len(odom) == len(model.time_s)
        np.testing.assert_allclose(odom[:, 1:4], model.pose[:, k], atol=1e-9, err_msg=name)
    late = model.time_s >= 2.0
    est = series["/f3/leader_estimate"]
    np.testing.assert_allclose(est[:, 1:6], model.estimate[-len(est):, 3], atol=1e-9)
    assert m["duration_s"] == pytest.approx(20.0)
    assert late.any()
