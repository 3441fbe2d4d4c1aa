"""Issue 7 item 4: a follower's process is killed mid-run and restarted.

On the triangle (leader -> f1 -> f2 -> f3 -> f1), killing f2's software cuts f3 off from the
leader; f1 keeps its path. Judged from the bags of a nominal run and a run with
``--kill f2@10 --respawn 3`` (both lockstep, so the two are comparable tick by tick).
"""
from __future__ import annotations

import concurrent.futures
import time
from pathlib import Path

import numpy as np
import pytest

from bringup_scripts.testing import run_swarm
from swarm_ros import shm

KILL_S, RESPAWN_S, DURATION_S = 10.0, 3.0, 32.0
STEP_S = 0.02  # the triangle's 50 Hz


@pytest.mark.graph
def test_killed_follower_cut_off_neighbour_holds_and_both_rejoin(
        tmp_path: Path, domain_id: int, second_domain_id: int) -> None:
    started = time.time()
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        nominal_f = pool.submit(run_swarm, "triangle.yaml", tmp_path, DURATION_S,
                                name="nominal", domain_id=domain_id)
        faulty_f = pool.submit(run_swarm, "triangle.yaml", tmp_path, DURATION_S, name="dropout",
                               domain_id=second_domain_id,
                               extra=("--kill", f"f2@{KILL_S:g}", "--respawn", f"{RESPAWN_S:g}"),
                               expect_dropout=True)
        nominal, faulty = nominal_f.result(), faulty_f.result()

    # f1 still hears the leader: it keeps formation while f2 is gone (issue: <= 2x nominal)
    window = {"after": KILL_S, "until": KILL_S + RESPAWN_S + 5.0}
    f1_nominal = float(np.sqrt(np.mean(nominal.formation_error("f1", **window) ** 2)))
    f1_faulty = float(np.sqrt(np.mean(faulty.formation_error("f1", **window) ** 2)))
    print(f"f1 formation RMSE while f2 is down: {f1_faulty:.4f} m (nominal {f1_nominal:.4f} m)")
    assert f1_faulty <= 2.0 * max(f1_nominal, 0.005)

    # f3 hears only f2: cut off, it stops (safe mode) and says so
    f3 = faulty.series["/f3/odom"]
    held = (f3[:, 0] > KILL_S + 1.0) & (f3[:, 0] < KILL_S + RESPAWN_S)
    assert held.any() and np.max(np.abs(f3[held, 4])) < 1e-9  # v = 0 while cut off
    log = (tmp_path / "dropout.logs" / "host_f3_controllers.log").read_text()
    assert "no fresh leader estimate: stopping (safe mode)" in log
    assert "f2 silent for more than" in log
    # ... on /rosout and, once a second, on /diagnostics (swarm_ros/diagnostics.py): the report
    # lists both, and f2's silent controller; the nominal run raised nothing
    warned = faulty.metrics["warnings"]
    safe = [w for w in warned if w["source"] == "/diagnostics" and w["robot"] == "f3"
            and w["message"] == "safe mode: no fresh leader estimate"]
    assert safe and KILL_S < safe[0]["t_s"] <= KILL_S + 2.0, warned
    assert safe[-1]["until_s"] <= KILL_S + RESPAWN_S + 3.0, warned  # it ends with the rejoin
    assert any(w["source"] == "/rosout" and w["name"] == "f3.follower_node"
               and "safe mode" in w["message"] for w in warned), warned
    assert any(w["robot"] == "f2" and w["level"] == "ERROR"
               and w["message"] == "controller silent" for w in warned), warned
    assert nominal.metrics["warnings"] == []

    # f2 was really gone, at the ticks asked for, and came back with what it had learned
    slip = faulty.series["/f2/slip_estimate"]
    k = int(np.argmax(np.diff(slip[:, 0])))
    last, first = slip[k], slip[k + 1]
    print(f"f2 silent from {last[0]:.2f} s to {first[0]:.2f} s of simulated time; slip estimate "
          f"{last[1]:.4f}/{last[2]:.4f} before, {first[1]:.4f}/{first[2]:.4f} after")
    assert last[0] == pytest.approx(KILL_S - STEP_S)  # killed before the tick of KILL_S
    assert KILL_S + RESPAWN_S <= first[0] <= KILL_S + RESPAWN_S + 0.1  # back within 5 ticks
    assert first[1] == first[2] == pytest.approx((last[1] + last[2]) / 2, abs=1e-6)
    assert first[1] != pytest.approx(1.0, abs=0.05)  # not the default: it had learned ~1.5
    assert (tmp_path / "dropout.logs" / "host_f2_controllers.restart1.log").exists()
    # the killed process's shared memory went with it (swarm_ros/shm.py), not into /dev/shm
    left = [p.name for p in shm.stale_segments(min_age_s=0.0) if p.stat().st_mtime >= started]
    assert left == [], f"stale Fast DDS segments of this test's runs: {left}"

    # both rejoin and converge again
    for f in ("f2", "f3"):
        final = faulty.formation_error(f, after=DURATION_S - 2.0)
        print(f"{f}: formation error over the last 2 s <= {final.max():.3f} m")
        assert final.max() < 0.1
