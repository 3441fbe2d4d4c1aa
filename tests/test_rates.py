"""Any rate from 20 to 100 Hz (issue 18, item 4): the shipped laws at other control rates, in the
numpy model (the graph's lockstep timing), and bringup's one line outside the measured region."""
from __future__ import annotations

import dataclasses

import pytest

from bringup_scripts.bench.rates import errors
from bringup_scripts.bringup import topology_file
from bringup_scripts.bringup.check import outside_measured_region


@pytest.mark.parametrize("rate_hz", [20.0, 33.0, 100.0])
def test_the_leader_tracks_at_any_rate(rate_hz: float) -> None:
    assert errors("leader.yaml", rate_hz, 60.0)["leader_rmse_m"] <= 0.03


@pytest.mark.parametrize("rate_hz", [20.0, 100.0])
def test_the_triangle_holds_its_formation_at_any_rate(rate_hz: float) -> None:
    assert errors("triangle.yaml", rate_hz, 20.0)["formation_rmse_after_10s_m"] <= 0.03


def test_ten_hertz_is_measured_and_said() -> None:
    """10 Hz is outside the region: leader.yaml's leader does not track there (docs/laws.md)."""
    assert errors("leader.yaml", 10.0, 20.0)["leader_rmse_m"] > 0.03


def test_bringup_says_when_a_topology_is_outside_the_measured_region() -> None:
    for name in topology_file.shipped_names():
        assert outside_measured_region(topology_file.load(name)) is None, name
    triangle = topology_file.load("triangle.yaml")
    slow = outside_measured_region(dataclasses.replace(triangle, rate_hz=10.0))
    assert slow is not None and "10" in slow and "\n" not in slow
    leader = dataclasses.replace(triangle.leader, controller=(("k10", 40.0),))
    stiff = dataclasses.replace(triangle, robots=(leader, *triangle.followers))
    assert "k10" in (outside_measured_region(stiff) or "")
