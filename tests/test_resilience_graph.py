"""Issue 26, in the graph (lockstep, judged against the sim's poses): a lying neighbour.

Every link out of f1 delivers false estimates for a while (tests/tools/lies.py). On the triangle
(one source each) the issue's injection (x = 100, y = -100, v = 50, omega = 40 for 1 s) is
refused whole, every message of it said and counted (report, /diagnostics), and every follower is
back within 0.05 m of its slot 5 s after it ends. On a graph where every follower hears three
sources, a plausible lie (the pose 0.5 m off, its rates true: under the gate, and taken once its
sender's reference lapses) leaves every follower within 0.05 m with F = 1 (W-MSR), and not
without it: the control that shows the test can fail.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from bringup_scripts.bags.reader import read_messages
from bringup_scripts.bringup import topology_file
from bringup_scripts.report import metrics as report
from bringup_scripts.testing import SwarmBag, run_swarm
from tests.tools.lies import INJECTION, lying

pytestmark = pytest.mark.graph
ROBUST5 = Path(__file__).parent / "data" / "resilient" / "robust5.yaml"
PERIOD_S = 0.02


def lie_run(tmp_path: Path, topology: Path, lie: dict, faulty: int | None = None) -> SwarmBag:
    path = lying(topology, "f1", tmp_path / "lying.yaml", lie, faulty, duration_s=20.0)
    return run_swarm(path, tmp_path, 20.0, name="bag")


def test_the_issues_injection_on_the_triangle_is_refused_whole_said_and_recovered_from(
        tmp_path: Path) -> None:
    bag = lie_run(tmp_path, topology_file.SHIPPED / "triangle.yaml",
                  {"start_s": 10.0, "duration_s": 1.0, **INJECTION})
    injected = round(1.0 / PERIOD_S)  # f1's estimates stamped in [10, 11) s, all through the link
    m = report.compute(bag.bag_dir)
    assert m["refused_inputs"] == {"f2": {"refused_estimates": injected, "gated_estimates": 0}}
    said = [w for w in m["warnings"] if w["robot"] == "f2" and "refusing an estimate from f1"
            in w["message"]]
    assert said and "speed 50 m/s beyond the leader's" in said[0]["message"]
    assert f"refused inputs f2: 0 gated estimates" not in report.format_text(m)
    assert f"refused inputs f2: {injected} refused estimates" in report.format_text(m)
    statuses = [(s.level, dict((kv.key, kv.value) for kv in s.values))
                for d in read_messages(bag.bag_dir, ["/diagnostics"]) for s in d.message.status
                if s.name == "swarm: robot f2"]
    assert any(level == 1 and v.get("refused_estimates") == str(injected) for level, v in statuses)
    for f in ("f1", "f2", "f3"):  # back within 0.05 m of its slot 5 s after the lie ended
        assert bag.formation_error(f, after=16.0).max() < 0.05, f


@pytest.fixture(scope="module")
def shifted(tmp_path_factory: pytest.TempPathFactory) -> dict[int, SwarmBag]:
    lie = {"start_s": 10.0, "duration_s": 2.0, "shift_m": [0.5, 0.0]}
    return {f: lie_run(tmp_path_factory.mktemp(f"f{f}"), ROBUST5, lie, f) for f in (0, 1)}


@pytest.mark.xdist_group("robust5")
def test_with_f1_a_plausible_lie_moves_no_honest_follower_off_its_slot(
        shifted: dict[int, SwarmBag]) -> None:
    bag = shifted[1]
    for f in ("f1", "f2", "f3", "f4", "f5"):
        assert bag.formation_error(f, after=5.0).max() < 0.05, f
    # refused (and said) at least until its sender's reference lapsed (0.5 s), then outvoted
    refused = report.compute(bag.bag_dir)["refused_inputs"]
    assert sorted(refused) == ["f2", "f3", "f4", "f5"], refused
    assert all(c["refused_estimates"] >= 0.5 / PERIOD_S for c in refused.values()), refused


@pytest.mark.xdist_group("robust5")
def test_without_f_the_same_lie_moves_the_followers_that_hear_the_liar(
        shifted: dict[int, SwarmBag]) -> None:
    bag = shifted[0]
    worst = max(bag.formation_error(f, after=5.0).max() for f in ("f4", "f5"))
    assert worst > 0.05, worst  # what W-MSR prevents (0.098 m when measured)
