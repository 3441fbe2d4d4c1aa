"""Issue 26, the laws: plausibility from the physics, the gate, and W-MSR (no rclpy).

Each check against the property it promises: an honest robot's odometry (noisy, slipping,
turning, stopping) is never refused and a teleport or an impossible speed always is; an honest
neighbour's estimate is inside the gate; and whatever up to F faulty sources say, W-MSR's source
lies between the correct sources' values and the observer's own (LeBlanc et al. 2013).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_core.observer import (
    Gate,
    LeaderEstimate,
    SampleLimits,
    disagreement_problem,
    from_leader_state,
    msr_keep,
    msr_trimmed,
    ordered_step,
    ObserverGains,
    Source,
    sample_problem,
)
from formation_core.plausibility import MotionLimits, OdometryCheck, OdometrySample, odometry_problem

TOP_M_S, TOP_RAD_S = 10.0, 100.0  # r u_max, r u_max / R of the default wheel
LIMITS = MotionLimits(TOP_M_S, TOP_RAD_S)


def honest_run(rng: np.random.Generator, steps: int, noise_m: float, noise_rad: float,
               slip: float, dt: float = 0.02) -> list[OdometrySample]:
    """A diff-drive robot's odometry under slip (ground speed = commanded / slip), commands
    changing, stopping and reversing, with Gaussian pose noise."""
    x = y = th = 0.0
    out = []
    v = w = 0.0
    for k in range(steps):
        if k % 25 == 0:  # a new command every half second, now and then a stop
            v = 0.0 if rng.random() < 0.2 else rng.uniform(-1.0, 1.0) * TOP_M_S / 2
            w = 0.0 if rng.random() < 0.2 else rng.uniform(-1.0, 1.0) * TOP_RAD_S / 4
        gv, gw = v / slip, w / slip
        x += gv * math.cos(th) * dt
        y += gv * math.sin(th) * dt
        th += gw * dt
        out.append(OdometrySample(k * dt, (x + rng.normal(0, noise_m), y + rng.normal(0, noise_m),
                                           th + rng.normal(0, noise_rad)), gv, gw))
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), slip=st.sampled_from([0.6, 1.0, 1.5, 3.0]),
       noise=st.sampled_from([(0.0, 0.0), (0.003, 0.005), (0.01, 0.01)]))
def test_an_honest_robots_odometry_is_never_refused(seed: int, slip: float,
                                                    noise: tuple[float, float]) -> None:
    check = OdometryCheck(LIMITS)
    for odom in honest_run(np.random.default_rng(seed), 500, *noise, slip):
        assert check.problem(odom) is None, odom
    assert check.refused == 0


def test_a_teleport_an_impossible_speed_and_a_flood_between_true_odometries_are_refused() -> None:
    true = honest_run(np.random.default_rng(1), 100, 0.003, 0.005, 1.5)
    check = OdometryCheck(LIMITS)
    refused = 0
    for k, odom in enumerate(true):
        assert check.problem(odom) is None
        if k % 3 == 0:  # an intruder's pose between two true ones, at a finite speed
            fake = OdometrySample(odom.stamp_s + 0.001, (100.0, -100.0, 0.0), 1.0, 0.0)
            assert check.problem(fake) is not None
            refused += 1
        if k % 7 == 0:  # beyond any wheel of this kind, where the robot is
            fast = OdometrySample(odom.stamp_s + 0.002, odom.pose, 3 * TOP_M_S, 0.0)
            assert "speed" in (check.problem(fast) or "")
            refused += 1
    assert check.refused == refused
    # a pose source that relocalized: refused at first, taken afresh restart_s after the last
    last = true[-1]
    moved = [OdometrySample(last.stamp_s + 0.02 * (k + 1), (last.pose[0] + 5, last.pose[1], 0.0),
                            0.0, 0.0) for k in range(40)]
    verdicts = [check.problem(o) is None for o in moved]
    first_taken = verdicts.index(True)
    assert not any(verdicts[:first_taken]) and all(verdicts[first_taken:])
    assert moved[first_taken].stamp_s - last.stamp_s > LIMITS.restart_s - 1e-9


def test_the_jump_bound_is_the_larger_speed_over_the_interval() -> None:
    prev = OdometrySample(0.0, (0.0, 0.0, 0.0), 1.0, 0.0)
    ok = OdometrySample(0.1, (0.1 * 2 * 1.0 + LIMITS.tolerance_m - 1e-6, 0.0, 0.0), 1.0, 0.0)
    far = OdometrySample(0.1, (0.1 * 2 * 1.0 + LIMITS.tolerance_m + 1e-6, 0.0, 0.0), 1.0, 0.0)
    assert odometry_problem(ok, prev, LIMITS) is None
    assert "pose moved" in (odometry_problem(far, prev, LIMITS) or "")
    turned = OdometrySample(0.1, (0.0, 0.0, LIMITS.tolerance_rad + 0.01), 0.0, 0.0)
    assert "heading" in (odometry_problem(turned, OdometrySample(0.0, (0, 0, 0), 0, 0), LIMITS) or "")


def test_a_sample_whose_rates_leave_the_leaders_speeds_within_a_period_is_refused() -> None:
    limits = SampleLimits(TOP_M_S, TOP_RAD_S, period_s=0.02)
    good = from_leader_state(1.0, (0.0, 0.0, 0.0), 1.0, 0.5, 2.0, 1.0)
    assert sample_problem(good, None, limits) is None
    rate = LeaderEstimate(1.0, good.pose, good.pose_rate, 1.0, 1e6, 0.5, 0.0)  # v' = 1e6: finite
    assert "rates" in (sample_problem(rate, None, limits) or "")
    fast = from_leader_state(1.0, (0.0, 0.0, 0.0), 50.0, 40.0)  # the injection
    assert "speed" in (sample_problem(fast, None, limits) or "")


def test_the_gate_takes_an_honest_neighbour_and_widens_only_while_nothing_agrees() -> None:
    gate = Gate()
    own = from_leader_state(2.0, (1.0, 2.0, 0.3), 1.0, 0.2)
    honest = from_leader_state(2.0, (1.02, 1.99, 0.31), 1.05, 0.21)
    assert disagreement_problem(honest, own, gate) is None
    off = from_leader_state(2.0, (1.0 + 1.5, 2.0, 0.3), 1.0, 0.2)
    assert "prediction" in (disagreement_problem(off, own, gate) or "")
    assert disagreement_problem(off, own, gate, coasted_s=0.5) is None  # 1 + 2 * 0.5 m
    wrong_speed = from_leader_state(2.0, own.pose, 1.0 + 2.5, 0.2)
    assert "speed" in (disagreement_problem(wrong_speed, own, gate) or "")


values = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(f=st.integers(1, 2), extra=st.integers(0, 2), data=st.data())
def test_msr_keeps_only_values_between_the_correct_ones_and_its_own(f: int, extra: int,
                                                                     data: st.DataObject) -> None:
    """W-MSR's safety: whatever up to F sources say, every value kept of a component lies in
    [min, max] of the correct sources' values and the observer's own (0 here)."""
    n = 2 * f + 1 + extra
    faulty = data.draw(st.integers(0, f))
    honest = data.draw(st.lists(values, min_size=n - faulty, max_size=n - faulty))
    liars = data.draw(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=faulty,
                               max_size=faulty))
    vals = honest + liars
    keep = msr_keep(vals, f)
    kept = [v for v, k in zip(vals, keep) if k]
    assert kept, "W-MSR kept nothing of a component"
    lo, hi = min(honest + [0.0]), max(honest + [0.0])
    assert all(lo <= v <= hi for v in kept), (vals, keep)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_msr_trimmed_source_is_inside_the_correct_sources_per_component(seed: int) -> None:
    rng = np.random.default_rng(seed)
    own = from_leader_state(1.0, rng.normal(0, 0.1, 3), 1.0, 0.2)
    honest = [from_leader_state(1.0, own.pose + rng.normal(0, 0.05, 3), 1.0 + rng.normal(0, 0.1),
                                0.2 + rng.normal(0, 0.1)) for _ in range(3)]
    liar = from_leader_state(1.0, rng.uniform(-100, 100, 3), rng.uniform(-9, 9), rng.uniform(-9, 9))
    sources = honest + [liar]
    weight, start, _ = msr_trimmed(own, [1.0] * 4, sources, sources, 1)
    assert weight >= 2.0  # at least two of four kept in every component
    rel = [(e.pose[0], e.pose[1], e.v, e.omega) for e in honest]
    mine = (own.pose[0], own.pose[1], own.v, own.omega)
    got = (start.pose[0], start.pose[1], start.v, start.omega)
    for c in range(4):
        column = [r[c] for r in rel] + [mine[c]]
        assert min(column) - 1e-12 <= got[c] <= max(column) + 1e-12, c


def test_an_ordered_step_with_f1_is_not_steered_by_one_liar_and_f0_is() -> None:
    gains = ObserverGains(1.0, 800.0, 20.0, 250.0, 20.0)
    t0, t1 = 1.0, 1.02
    own = from_leader_state(t0, (0.0, 0.0, 0.0), 1.0, 0.0)

    def src(y: float, t: float) -> LeaderEstimate:
        return from_leader_state(t, (t - t0, y, 0.0), 1.0, 0.0)

    sources = [Source(1.0, src(0.0, t1), src(0.0, t0), True) for _ in range(3)]
    sources.append(Source(1.0, src(0.8, t1), src(0.8, t0), True))  # plausible, 0.8 m off
    clean = ordered_step(own, sources[:3], gains, t1)
    resilient = ordered_step(own, sources, gains, t1, tolerate=1)
    assert np.allclose(resilient.pose, clean.pose, atol=1e-12) and abs(resilient.pose[1]) < 1e-12
    # without F the mean is 0.2 m off, and the pose moves (1 - exp(-theta h)) of the way to it
    pulled = ordered_step(own, sources, gains, t1).pose[1]
    assert pulled == pytest.approx(0.2 * (1 - math.exp(-0.02)), rel=1e-6)
