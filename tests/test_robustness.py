"""Issue 7, items 1-3: slip that varies, noisy and late sensing, lossy links."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from bringup_scripts.bench import robustness
from bringup_scripts.bringup import topology_file
from bringup_scripts.report import golden
from bringup_scripts.report import metrics as report
from bringup_scripts.testing import run_swarm
from formation_core.kinematics import ConstantSlip
from formation_core.slip import VaryingSlip, slip_field
from swarm_ros.links import LinkChannel, channels, parameters

# -- pure pieces -------------------------------------------------------------------------------


def test_varying_slip_ramps_and_patches_override() -> None:
    field = VaryingSlip(1.5, 1.5, ramp=(2.0, 1.0, 10.0, 4.0),
                        patches=((4.0, 8.0, -1.0, 1.0, 1.2, 1.9),))
    assert field.ratios(5.0, 0.0, 0.0) == (1.5, 1.5)
    assert field.ratios(12.0, 0.0, 0.0) == pytest.approx((1.75, 1.25))  # half-way
    assert field.ratios(30.0, 0.0, 0.0) == (2.0, 1.0)
    assert field.ratios(30.0, 5.0, 0.5) == (1.2, 1.9)  # inside the patch, at any time
    assert field.ratios(30.0, 5.0, 1.5) == (2.0, 1.0)  # beside it
    assert isinstance(slip_field(1.5, 1.5), ConstantSlip)
    with pytest.raises(ValueError):
        VaryingSlip(1.5, 1.5, patches=((0, 1, 0, 1, 0.0, 1.0),))


def test_a_lossy_link_loses_its_share_delays_the_rest_and_is_seeded() -> None:
    link = LinkChannel(drop=0.3, delay_s=0.1, outages=((50.0, 10.0),), seed=4, name="f1->f2")
    delivered = []
    for k in range(10000):
        now = k * 0.01
        link.offer(k, now)
        delivered += [(now, m) for m in link.due(now)]
    outage = sum(1 for k in range(10000) if 50.0 <= k * 0.01 < 60.0)
    assert link.lost - outage == pytest.approx(0.3 * (10000 - outage), rel=0.05)
    assert all(now == pytest.approx(m * 0.01 + 0.1, abs=1e-6) for now, m in delivered)
    assert not any(50.0 <= m * 0.01 < 60.0 for _, m in delivered)
    again = LinkChannel(drop=0.3, delay_s=0.1, outages=((50.0, 10.0),), seed=4, name="f1->f2")
    kept = [m for m in range(10000) if again.offer(m, m * 0.01)]
    assert kept[:len(delivered)] == [m for _, m in delivered]  # the same seed loses the same
    parsed = channels(parameters({"f1": topology_file.load(_lossy_file()).link("f1", "f2")}), "f2")
    assert parsed["f1"].drop == 0.3 and parsed["f1"].delay_s == 0.1


def _lossy_file(tmp: Path | None = None, drop: float = 0.3, delay: float = 0.1) -> Path:
    data = yaml.safe_load((topology_file.SHIPPED / "triangle.yaml").read_text())
    data["name"] = "lossy"
    data["links"] = {"drop": drop, "delay_s": delay, "seed": 1}
    path = (tmp or Path("/tmp")) / f"lossy_{drop}_{delay}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


# -- through the graph ---------------------------------------------------------------------------


@pytest.mark.graph
def test_lossy_late_links_keep_the_triangle_bounded(tmp_path: Path, domain_id: int) -> None:
    """30 % loss and 100 ms on every link (issue 7 target: <= 0.2 m); the faults really acted:
    the estimates differ from the golden perfect-link run."""
    bag = run_swarm(_lossy_file(tmp_path), tmp_path, 20.0, name="lossy", domain_id=domain_id)
    m = bag.metrics
    print("30 % loss, 100 ms: formation RMSE", m["formation_rmse_m"], "after 10 s",
          m["formation_rmse_after_10s_m"])
    assert m["formation_rmse_after_10s_m"] <= 0.2
    lossy = bag.series["/f3/leader_estimate"]
    perfect = report.load_series(golden.GOLDEN_DIR / "triangle")["/f3/leader_estimate"]
    n = min(len(perfect), len(lossy))
    assert np.max(np.abs(lossy[:n, 1:3] - perfect[:n, 1:3])) > 1e-3


@pytest.mark.graph
def test_adaptive_re_settles_after_each_slip_patch_and_beats_fixed(tmp_path: Path,
                                                                    domain_id: int) -> None:
    """The first 30 s of patches.yaml: in and out of 'wet' (1.2 / 1.9)."""
    variants = {mode: robustness.variant("patches.yaml", f"p_{mode}", {},
                                         {"controller": {"mode": mode}})
                for mode in ("adaptive", "fixed")}
    bags = robustness.run_variants(variants, 30.0, tmp_path, 2, domain_id)
    adaptive, fixed = bags["adaptive"].metrics, bags["fixed"].metrics
    print("patches 30 s: formation RMSE adaptive", adaptive["formation_rmse_after_10s_m"], "fixed",
          fixed["formation_rmse_after_10s_m"])
    assert adaptive["formation_rmse_after_10s_m"] < 0.5 * fixed["formation_rmse_after_10s_m"]
    changes = robustness.resettling(bags["adaptive"], "f1")
    print("f1 slip changes (t, settling):", changes)
    assert len(changes) >= 3  # start, into wet, out of wet
    wet = [s for t0, s in changes if t0 > 5.0]
    assert wet[0] is not None and wet[0] < 8.0  # re-settled inside the patch


@pytest.mark.graph
def test_noisy_late_pose_is_what_controllers_see_and_truth_is_judged(tmp_path: Path,
                                                                      domain_id: int) -> None:
    data = robustness.variant("triangle.yaml", "noisy", {},
                              {"sensing": {"pose_noise_m": 0.01, "delay_s": 0.04, "seed": 2}})
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(data))
    bag = run_swarm(path, tmp_path, 10.0, name="noisy", domain_id=domain_id)
    series = bag.series
    truth, seen = series["/f1/odom"], series["/f1/odom_measured"]
    assert len(truth) == len(seen)
    # the measured pose lags the truth by 2 ticks and scatters around it by about sigma
    lagged = seen[2:, 1:3] - truth[:-2, 1:3]
    print("noise std", lagged.std(axis=0), "formation RMSE", bag.metrics["formation_rmse_m"])
    assert np.allclose(lagged.std(axis=0), 0.01, rtol=0.2)
    assert abs(lagged.mean()) < 0.003
    late = np.concatenate([bag.formation_error(f, after=7.0) for f in ("f1", "f2", "f3")])
    print("formation RMSE over 7-10 s", float(np.sqrt(np.mean(late ** 2))))
    assert np.sqrt(np.mean(late ** 2)) < 0.1  # 10 mm and 40 ms: the formation still forms
