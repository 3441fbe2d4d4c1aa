"""The safety filter through the real ROS graph (issue 7, collisions), judged from the bags:
on crossing.yaml no two robots' centres ever come closer than min_separation_m, the same scenario
without the filter does, and the formation still converges."""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import swarm

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import topology_file
from bringup_scripts.report.metrics import load_series
from formation_core.safety import SafetyParams, separation_tolerance, step_deviation_bound
from swarm_ros.params import check_safety_overrides

pytestmark = pytest.mark.graph

# Every approach the filter acts on is over by 15 s (the closest, leader-f1, at 8.2 s); over
# 15-20 s the followers' formation RMSE is at most 0.008 m (the band: 0.05 m).
DURATION_S = 20.0
SETTLED_AFTER_S = 15.0  # the formation is judged over the run's last 5 s
BAND_M = 0.05  # the band every shipped scenario's formation meets (README: after 10 s)


def lockstep(topology: str | Path, duration: float, out: Path, name: str, domain: int) -> dict:
    proc = swarm("run", str(topology), "--duration", str(duration), "--out", str(out), "--name",
                 name, "--json", "--quiet", "--lockstep", domain=domain, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def closest(series: dict[str, np.ndarray], names: list[str], ahead_m: float = 0.0
            ) -> tuple[float, str, float]:
    """Least distance over every pair and tick (between points ``ahead_m`` ahead of the
    centres): (distance [m], pair, t [s])."""
    best = (np.inf, "", 0.0)
    for a, b in itertools.combinations(names, 2):
        oa, ob = series[f"/{a}/odom"], series[f"/{b}/odom"]
        assert np.array_equal(oa[:, 0], ob[:, 0])  # lockstep: one sample per tick, same stamps
        pa = oa[:, 1:3] + ahead_m * np.column_stack([np.cos(oa[:, 3]), np.sin(oa[:, 3])])
        pb = ob[:, 1:3] + ahead_m * np.column_stack([np.cos(ob[:, 3]), np.sin(ob[:, 3])])
        d = np.hypot(*(pa - pb).T)
        k = int(np.argmin(d))
        if d[k] < best[0]:
            best = (float(d[k]), f"{a}-{b}", float(oa[k, 0]))
    return best


def twists(bag: Path, topic: str) -> np.ndarray:
    return np.array([(m.message.linear.x, m.message.angular.z) for m in read_messages(bag)
                     if m.topic == topic])


def test_crossing_keeps_the_separation_and_the_formation_converges(tmp_path: Path,
                                                                    domain_id: int) -> None:
    topo = topology_file.load("crossing.yaml")
    assert topo.safety is not None
    params = check_safety_overrides(topo.safety, topo.rate_hz)
    d = params.min_separation_m
    names = [r.name for r in topo.robots]
    followers = [r.name for r in topo.followers]

    # the same scenario without its safety section
    raw = yaml.safe_load(topology_file.resolve("crossing.yaml").read_text())
    del raw["safety"]
    bare = tmp_path / "crossing_bare.yaml"
    bare.write_text(yaml.safe_dump(raw))
    lockstep(bare, 6.0, tmp_path, "bare", domain_id)
    free = load_series(tmp_path / "bare")
    assert not any(t.endswith("/safety") for t in free)  # safety off: no filter ran
    free_min = closest(free, names)

    metrics = lockstep("crossing.yaml", DURATION_S, tmp_path, "safe", domain_id)
    safe = load_series(tmp_path / "safe")
    safe_min = closest(safe, names)
    lookahead_min = closest(safe, names, params.lookahead_m)
    print(f"closest centres: {safe_min[0]:.4f} m ({safe_min[1]} at {safe_min[2]:.2f} s) with the "
          f"filter, {free_min[0]:.4f} m ({free_min[1]} at {free_min[2]:.2f} s) without; "
          f"look-ahead points {lookahead_min[0]:.4f} m (D = {params.lookahead_separation_m:.2f} m)")

    # without the filter the paths do cross too close; with it the centres never come closer
    # than d, and the barrier's own quantity holds too (within the proven sampling tolerance)
    assert free_min[0] < d  # the scenario needs the filter: unfiltered, two robots come too close
    assert safe_min[0] >= d
    # the proven sampling tolerance (docs/safety.md): each step of a turning robot's look-ahead
    # point is off the straight one by dt |u| |omega dt| / 2; the pair's sum over gamma dt
    dt = 1.0 / topo.rate_hz
    deviation = {n: step_deviation_bound(
        np.column_stack([safe[f"/{n}/odom"][:, 4], params.lookahead_m * safe[f"/{n}/odom"][:, 5]]),
        safe[f"/{n}/odom"][:, 5], dt) for n in names}
    worst = max(float(np.max(deviation[a] + deviation[b])) for a, b in itertools.combinations(names, 2))
    tolerance = separation_tolerance(worst, dt, params)
    print(f"sampling tolerance {tolerance * 1e3:.2f} mm")
    assert lookahead_min[0] >= params.lookahead_separation_m - tolerance

    # every follower's filter answered every tick (the lockstep clock waited for it), acted
    # somewhere, and passed the controller's command through untouched wherever it did not act
    acted = {}
    for f in followers:
        report = safe[f"/{f}/safety"]
        np.testing.assert_array_equal(report[:, 0], safe[f"/{f}/odom"][:, 0])
        nominal = twists(tmp_path / "safe", f"/{f}/cmd_vel_nominal")
        sent = twists(tmp_path / "safe", f"/{f}/cmd_vel")
        assert len(nominal) == len(sent) == len(report)
        idle = report[:, 2] == 0
        np.testing.assert_array_equal(sent[idle], nominal[idle])
        assert np.all(np.any(sent[~idle] != nominal[~idle], axis=1))
        acted[f] = int((~idle).sum())
    print("ticks the filter acted:", acted)
    assert sum(acted.values()) > 0

    # the leader runs no filter (the followers give way to it): its run is the same as without
    np.testing.assert_array_equal(safe["/leader/odom"][: len(free["/leader/odom"])],
                                  free["/leader/odom"])

    # and the formation converges: every follower within the band over the last 5 s
    lead = safe["/leader/odom"]
    rmse = {}
    for f in followers:
        odom, offset = safe[f"/{f}/odom"], safe[f"/{f}/formation_offset"]
        t = odom[:, 0]
        slot = np.column_stack([np.interp(t, offset[:, 0], offset[:, c]) for c in (1, 2)])
        error = np.hypot(*(lead[:, 1:3] + slot - odom[:, 1:3]).T)
        late = t >= SETTLED_AFTER_S
        rmse[f] = float(np.sqrt(np.mean(error[late] ** 2)))
    print(f"formation RMSE after {SETTLED_AFTER_S:.0f} s:", {f: round(e, 4) for f, e in rmse.items()},
          "report:", {k: metrics[k] for k in ("formation_rmse_m", "formation_rmse_after_10s_m",
                                              "formation_settling_time_s")})
    assert max(rmse.values()) <= BAND_M


def test_bad_safety_section_is_one_line(tmp_path: Path, domain_id: int) -> None:
    text = topology_file.resolve("crossing.yaml").read_text().replace(
        "safety: {min_separation_m: 0.3}", "safety: {min_separation_m: 0.3, gamma: 80.0}")
    path = tmp_path / "fast.yaml"
    path.write_text(text)
    out = swarm("check", str(path), domain=domain_id, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == (f"swarm: error: {path}: safety: gamma must be <= the control rate "
                                  "50 Hz (gamma dt <= 1), got 80.0")
    assert SafetyParams().gamma * 0.02 <= 1.0  # the defaults are fine at 50 Hz
