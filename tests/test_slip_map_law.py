"""The slip map's law (issue 28; formation_core/slipmap.py, docs/slip_map.md), each part against
what it promises: a visit's slip is unbiased with an honest variance under pose noise; a merge
never counts knowledge twice and lets newer evidence win; the robot's own evidence corrects a
wrong cell and makes it doubt what the map said; the feed-forward fires only at a real step
of the map it agrees with, and its blend is never worse than the worse of its two inputs."""
from __future__ import annotations

import numpy as np
import pytest

from formation_core import slipmap
from formation_core.slipmap import MapGrid, SlipMap

GRID = MapGrid(cell_m=1.0, x_m=(-4.0, 4.0), y_m=(-4.0, 4.0))


def _map(values: dict[int, tuple[float, float, float]]) -> SlipMap:
    """A map knowing cells {index: (slip, variance, stamp)} on both sides."""
    m = slipmap.empty_map(GRID)
    for c, (s, v, t) in values.items():
        m.slip[c], m.variance[c], m.stamp[c] = s, v, t
    return m


def test_cells_are_found_and_centred_and_outside_is_none() -> None:
    assert GRID.columns == GRID.rows == 8 and GRID.cells == 64
    c = GRID.cell_of(0.5, -0.5)
    assert c == 3 * 8 + 4
    assert GRID.centre(c) == (0.5, -0.5)
    assert GRID.cell_of(4.0, 0.0) == -1 and GRID.cell_of(np.nan, 0.0) == -1
    assert np.array_equal(GRID.cell_of(np.array([-3.9, 9.0]), np.array([-3.9, 0.0])), [0, -1])


@pytest.mark.parametrize("bad", [dict(cell_m=0.0), dict(x_m=(1.0, 1.0)), dict(period_s=0.1, latency_s=0.2),
                                 dict(cell_m=0.001)])
def test_a_grid_that_cannot_be_is_refused_in_one_line(bad: dict) -> None:
    with pytest.raises(ValueError) as error:
        MapGrid(**bad)
    assert "\n" not in str(error.value)


def test_a_visit_is_unbiased_with_an_honest_variance_under_pose_noise() -> None:
    """400 visits of 0.6 m at slip 1.5 with 3 mm pose noise: the telescoped C/G has mean error
    within its standard error, and the normalised errors have a spread near 1 (the variance
    2 sigma^2 / C^2 is neither optimistic nor far too cautious)."""
    rng = np.random.default_rng(7)
    mu, sigma, steps = 1.5, 3e-3, 60
    step_c = 0.01  # commanded travel per period [m]
    z = []
    for _ in range(400):
        truth = np.cumsum(np.full(steps + 1, step_c / mu))
        seen = truth + rng.normal(0.0, sigma, truth.shape)
        c = np.full(steps, step_c)
        g = np.diff(seen)
        visit = slipmap.MapVisit(np.array(1), np.array([c.sum()] * 2), np.array([g.sum()] * 2),
                                 slipmap.at(slipmap.empty_map(GRID), np.array(1)),
                                 np.full(2, -np.inf), np.ones(2), np.zeros(2))
        slip, var = slipmap.visit_slip(visit, np.full(2, sigma**2))
        z.append((slip[0] - mu) / np.sqrt(var[0]))
    z = np.array(z)
    assert abs(z.mean()) < 3.0 / np.sqrt(len(z)) + 0.05
    assert 0.8 < z.std() < 1.2


def test_a_visit_against_the_command_or_without_travel_says_nothing() -> None:
    e = slipmap.at(slipmap.empty_map(GRID), np.array(1))
    for c, g in ((0.0, 0.0), (0.1, -0.1)):
        visit = slipmap.MapVisit(np.array(1), np.array([c, c]), np.array([g, g]), e,
                                 np.full(2, -np.inf), np.ones(2), np.zeros(2))
        _, var = slipmap.visit_slip(visit, np.full(2, 1e-6))
        assert np.all(np.isinf(var))


def test_merging_never_counts_knowledge_twice_nor_claims_more_than_its_best_source() -> None:
    a = _map({1: (1.5, 1e-4, 10.0), 2: (1.2, 4e-4, 12.0)})
    b = _map({1: (1.51, 2e-4, 11.0), 3: (2.0, 1e-4, 9.0)})
    once = slipmap.merge(a, b, 12.0, GRID.drift_per_s)
    for x, y in zip(slipmap.merge(once, once, 12.0, GRID.drift_per_s), once, strict=True):
        np.testing.assert_array_equal(x, y)
    # round and round a cycle of the graph: no variance shrinks, no value leaves its sources'
    again = once
    for _ in range(20):
        again = slipmap.merge(slipmap.merge(again, b, 12.0, GRID.drift_per_s), a, 12.0,
                              GRID.drift_per_s)
    np.testing.assert_allclose(again.variance, once.variance)
    assert 1.5 <= again.slip[1, 0] <= 1.51
    aged_a, aged_b = (slipmap.aged(m, 12.0, GRID.drift_per_s) for m in (a, b))
    merged = slipmap.aged(once, 12.0, GRID.drift_per_s)
    assert merged[1, 0] == pytest.approx(min(aged_a[1, 0], aged_b[1, 0]), rel=1e-3)
    assert 1.5 < once.slip[1, 0] < 1.51  # the variance-weighted mean, nearer the better
    assert once.slip[3, 0] == 2.0 and once.slip[2, 0] == 1.2  # what one knows, the other takes


def test_a_newer_measurement_that_disagrees_wins_the_merge_and_the_old_value_is_doubted() -> None:
    old = _map({1: (1.2, 1e-5, -40.0), 2: (1.2, 1e-5, -39.0), 5: (2.0, 1e-5, -20.0)})
    new = _map({1: (1.5, 1e-5, 12.0)})
    state = slipmap.first_state(GRID, old)
    after = slipmap.merge_into(state, new, 12.5, GRID.drift_per_s)
    assert after.map.slip[1, 0] == 1.5 and after.map.stamp[1, 0] == 12.0
    assert np.all(after.visit.distrust_s == 12.5) and np.allclose(after.visit.doubted, 1.2)
    _, p_doubted = slipmap.trusted(after, np.array(2), 12.5, GRID)  # the same old value: doubted
    _, p_other = slipmap.trusted(after, np.array(5), 12.5, GRID)  # another value: still trusted
    assert np.all(np.isinf(p_doubted)) and np.all(np.isfinite(p_other))


def _drive(state, cell_xy, mu_true, periods, t0, noise=0.0, rng=None):
    """Periods of 1 cm commanded travel at ``cell_xy``, the ground travelling 1 cm / mu_true."""
    t = t0
    for _ in range(periods):
        t += 0.02
        g = np.full(2, 0.01 / mu_true) + (0.0 if rng is None else rng.normal(0, noise, 2))
        state = slipmap.record(state, np.array([*cell_xy, 0.0]), True, np.full(2, 0.01), g,
                               np.full(2, max(noise, 1e-5) ** 2 / 2), t, GRID)
    return slipmap.settle(state, t, GRID), t  # as when the map is read


def test_own_evidence_that_contradicts_a_cell_replaces_it_and_a_later_match_restores_trust() -> None:
    here, there = GRID.cell_of(0.5, 0.5), GRID.cell_of(1.5, 0.5)
    state = slipmap.first_state(GRID, _map({here: (1.2, 1e-5, -40.0), there: (1.5, 1e-5, -30.0)}))
    state, t = _drive(state, (0.5, 0.5), 1.5, 30, 0.0)
    assert state.map.slip[here, 0] == pytest.approx(1.5, rel=1e-6)  # the cell is its own now
    assert np.all(state.visit.distrust_s > 0.0) and np.allclose(state.visit.doubted, 1.2)
    # the next cell's old knowledge agrees with the robot: not doubted (another value), and a
    # match with old knowledge of the doubted value is what restores trust
    state, _ = _drive(state, (1.5, 0.5), 1.5, 30, t)
    assert np.all(state.visit.distrust_s > 0.0)
    other = slipmap.first_state(GRID, _map({here: (1.2, 1e-5, -40.0)}))
    other = other._replace(visit=other.visit._replace(distrust_s=np.full(2, 5.0),
                                                      doubted=np.full(2, 1.2)))
    confirmed, _ = _drive(other, (0.5, 0.5), 1.2, 30, 5.0)
    assert np.all(np.isinf(confirmed.visit.distrust_s))


def test_a_visit_fused_with_a_cell_that_agrees_tightens_it() -> None:
    here = GRID.cell_of(0.5, 0.5)
    rng = np.random.default_rng(3)
    state = slipmap.first_state(GRID, _map({here: (1.5, 4e-4, 0.0)}))
    state, _ = _drive(state, (0.5, 0.5), 1.5, 50, 0.0, noise=1e-3, rng=rng)
    assert state.map.variance[here, 0] < 4e-4
    assert state.map.slip[here, 0] == pytest.approx(1.5, abs=0.03)


def _crossing(known: dict[int, tuple[float, float, float]], mu: float, var: float = 1e-6):
    """The feed-forward of a robot at x = 0.999 driving +x at 1 m/s into cell (1.5, 0.5)."""
    state = slipmap.first_state(GRID, _map(known))
    where = slipmap.crossing(np.array([0.999, 0.5, 0.0]), 1.0, 0.01, GRID, GRID.cell_of(0.9, 0.5))
    assert where.crossing
    return slipmap.feed_forward(state, np.full(2, mu), np.full(2, var), where, 1.0, GRID)


def test_the_feed_forward_fires_at_a_real_step_it_agrees_with() -> None:
    here, there = GRID.cell_of(0.5, 0.5), GRID.cell_of(1.5, 0.5)
    fed = _crossing({here: (1.5, 1e-5, 0.5), there: (2.0, 1e-5, 0.5)}, 1.5)
    assert fed.fed.all()
    jump = 1e-6 + (slipmap.JUMP_RELATIVE_STD * 1.5) ** 2
    p = 1e-5 + (GRID.drift_per_s * 2.0) ** 2 * 0.5
    np.testing.assert_allclose(fed.slip_estimate, 1.5 + jump / (jump + p) * 0.5)
    np.testing.assert_allclose(fed.variance, jump * p / (jump + p))
    # no step in the map: nothing; a robot that disagrees with the map here: nothing
    assert not _crossing({here: (1.5, 1e-5, 0.5), there: (1.51, 1e-5, 0.5)}, 1.5).fed.any()
    assert not _crossing({here: (1.5, 1e-5, 0.5), there: (2.0, 1e-5, 0.5)}, 1.8).fed.any()
    # the map knows nothing of here: its value there is taken where it differs from the estimate
    assert _crossing({there: (2.0, 1e-5, 0.5)}, 1.5).fed.all()
    assert not _crossing({there: (1.5, 1e-5, 0.5)}, 1.5).fed.any()
    # no crossing ahead and none behind: none; one just behind: the cell it entered
    assert not slipmap.crossing(np.array([0.5, 0.5, 0.0]), 1.0, 0.01, GRID, here).crossing
    behind = slipmap.crossing(np.array([1.004, 0.5, 0.0]), 1.0, 0.01, GRID, here)
    assert behind.crossing and (behind.src, behind.dst) == (here, there)


def test_a_crossing_beside_a_known_one_is_taken_for_it() -> None:
    """The map knows the crossing one cell over (y + 1): its far cell is taken for ours."""
    here, beside_here = GRID.cell_of(0.5, 0.5), GRID.cell_of(0.5, 1.5)
    beside_there = GRID.cell_of(1.5, 1.5)
    fed = _crossing({here: (1.5, 1e-5, 0.5), beside_here: (1.5, 1e-5, 0.5),
                     beside_there: (2.0, 1e-5, 0.5)}, 1.5)
    assert fed.fed.all() and np.all(fed.slip_estimate > 1.9)
    # beside, the near cell is of another ground than ours: no inference
    assert not _crossing({here: (1.5, 1e-5, 0.5), beside_here: (1.2, 1e-5, 0.5),
                          beside_there: (2.0, 1e-5, 0.5)}, 1.5).fed.any()


def test_the_blend_is_never_worse_than_the_worse_of_its_inputs() -> None:
    """The map enters V2 as a bounded prior: the blended estimate is a convex combination of the
    robot's and the map's, so its slip error is at most the larger of theirs (docs/laws.md)."""
    rng = np.random.default_rng(11)
    here, there = GRID.cell_of(0.5, 0.5), GRID.cell_of(1.5, 0.5)
    for _ in range(300):
        mu, value, truth = rng.uniform(0.6, 4.0, 3)
        var = rng.uniform(1e-8, 1e-2)
        fed = _crossing({here: (mu, 1e-6, 0.5), there: (value, rng.uniform(1e-8, 1e-2), 0.5)},
                        mu, var)
        worst = max(abs(mu - truth), abs(value - truth))
        assert np.all(np.abs(fed.slip_estimate - truth) <= worst + 1e-12)


def test_cells_round_trip_and_absurd_cells_are_refused_in_one_line() -> None:
    m = _map({3: (1.5, 1e-4, 2.0), 9: (2.0, 4e-4, 3.0)})
    m.variance[9, 1] = np.inf  # one side unknown
    cells = slipmap.cells_of(m)
    assert list(cells.index) == [3, 9]
    back = slipmap.map_of(cells, GRID)
    for a, b in zip(back, m, strict=True):
        np.testing.assert_array_equal(np.where(np.isfinite(m.variance), a, 0),
                                      np.where(np.isfinite(m.variance), b, 0))
    assert slipmap.cells_problem(cells, GRID, (0.5, 5.0), 3.0) is None
    bad = [cells._replace(index=np.array([9, 3])), cells._replace(index=np.array([3, 64])),
           cells._replace(slip=cells.slip * 10), cells._replace(slip=cells.slip * np.nan),
           cells._replace(variance=-cells.variance), cells._replace(stamp=cells.stamp + 100.0),
           cells._replace(slip=cells.slip[:1])]
    for cell in bad:
        problem = slipmap.cells_problem(cell, GRID, (0.5, 5.0), 3.0)
        assert problem is not None and "\n" not in problem


def test_publication_and_merging_keep_to_the_grid_s_times() -> None:
    g = MapGrid(period_s=0.2, latency_s=0.1)
    times = [k * 0.02 for k in range(60)]
    last, published = -np.inf, []
    for t in times:
        if slipmap.publishes(last, t, g):
            published.append(round(t, 6))
            last = t
    assert published == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert slipmap.due(0.2, 0.3, g) and not slipmap.due(0.2, 0.28, g)


def test_a_slip_outside_the_robot_s_bounds_is_never_written() -> None:
    """A stuck wheel (commanded travel, hardly any ground travel) measures a slip of 100: its
    robot does not write it (a neighbour would refuse the whole map for one such cell)."""
    here = GRID.cell_of(0.5, 0.5)
    state = slipmap.first_state(GRID)
    for k in range(30):
        state = slipmap.record(state, np.array([0.5, 0.5, 0.0]), True, np.full(2, 0.01),
                               np.full(2, 1e-4), np.full(2, 1e-12), 0.02 * k, GRID, (0.5, 5.0))
    kept = slipmap.settle(state, 0.6, GRID, bounds=(0.5, 5.0))
    assert not np.isfinite(kept.map.variance[here]).any()
    unbounded = slipmap.settle(state, 0.6, GRID)
    assert np.all(unbounded.map.slip[here] > 50.0)  # without the bounds it would have been
