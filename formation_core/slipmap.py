"""A slip map per robot (issue 28): what the ground's slip is where a robot has been, shared with
its neighbours, and used before a robot's wheels get there. Pure functions of arrays: a node
calls them for its robot, the swarm's tick (:mod:`formation_core.tick`) for every run at once.

The map is a grid of square cells (:class:`MapGrid`) with, per cell and wheel side (left, right),
the slip mu, its variance at the time it was last measured, and that time (:class:`SlipMap`).
A cell holds the ground under a robot's centre: the sim applies a patch's ratios to a robot by
its centre (:mod:`formation_core.slip`), so both wheels' slip is keyed by the centre's cell,
and a patch's unequal wheels are the cell's two layers. Knowledge fades: a cell's variance grows
by (drift mu)^2 per second since it was measured, with the identifier's own random walk of the
slip (``slip_drift_per_s``).

**What a robot writes** (:func:`record`): the identifier's inputs of every period
(:func:`formation_core.adaptation.period_travel`: commanded travel c at mu = 1, ground travel g
measured from pose increments) summed over a *visit* (a run of counted periods with the centre
in one cell). The visit's ratio C/G is the cell's slip, whatever the filter's lag: the sums of
measured increments telescope, so their noise is that of the visit's first and last poses
alone, var(G) = 2 sigma^2 (sigma^2 the wheel's measurement noise,
:func:`formation_core.adaptation.wheel_noise`). A cell's value is the visit's evidence fused with
what the cell held when the visit began (inverse-variance); where the two disagree beyond three
standard deviations (and :data:`MAP_TOLERANCE`), the robot's own evidence wins: the cell takes
the visit's value alone. Such a contradiction also makes the robot distrust every cell measured
before it (the ground changed since then, or the map is stale) until a visit agrees again with
a cell that old (:attr:`MapVisit.distrust_s`).

**What a robot merges** (:func:`merge`): a neighbour's map, cell by cell: where both know a
cell and agree, the inverse-variance weighted mean with the smaller of the two variances (so
merging the same knowledge twice, as it comes back around a cycle of the graph, changes
nothing, and no cell claims more certainty than its best source); where they disagree, the newer
measurement; where one knows, that one.

**What a robot uses** (:func:`feed_forward`): when its centre will be in another cell half a
control period ahead (the command being held over the period), and the map knows that cell and
says the slip changes there, each wheel's estimate is blended towards the map's value,
mu += w (mu_map - mu) with w = J / (J + P_map), J = var(mu) + (:data:`JUMP_RELATIVE_STD` mu)^2
the estimate's variance as a prior for another cell; the identifier's filter restarts from the
blended value with the blend's variance, and goes on learning from there. It fires only where
the map's step is real (more than three standard deviations and :data:`MAP_STEP`) and where the
map's value for the present cell agrees with the robot's own estimate (a map that is wrong here
is not believed about there), or the map does not know the present cell.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from formation_core.angles import components, reals

MAP_TOLERANCE = 0.03  # relative slip difference always taken as agreement (cells that straddle)
MAP_STEP = 0.02  # relative slip step between two cells below which the map says "no change"
JUMP_RELATIVE_STD = 0.1  # a wheel's estimate as a prior for another cell: its std grows by this
DECISIVE_RELATIVE_STD = 0.02  # a visit this certain judges the cell it is in (agree / contradict)
WRITE_RELATIVE_STD = 0.1  # a visit writes its cell from this certainty on
MODEL_RELATIVE_STD = 0.003  # floor of a visit's relative std: what the plant model may miss
SIGMAS = 3.0


@dataclass(frozen=True)
class MapGrid:
    """Cells of ``cell_m`` [m] covering x in ``x_m`` and y in ``y_m`` (rounded up to whole cells);
    outside it nothing is mapped. ``period_s``: how often a robot publishes its map;
    ``latency_s``: how long after a map's stamp its neighbours merge it (a lockstep run's maps
    are all there by then, so reruns stay identical; in real time one merges on arrival, if
    later); ``drift_per_s``: how fast knowledge fades (relative std per sqrt(s))."""

    cell_m: float = 1.0
    x_m: tuple[float, float] = (-32.0, 32.0)
    y_m: tuple[float, float] = (-32.0, 32.0)
    period_s: float = 0.2
    latency_s: float = 0.1
    drift_per_s: float = 0.002

    def __post_init__(self) -> None:
        values = (self.cell_m, *self.x_m, *self.y_m, self.period_s, self.latency_s,
                  self.drift_per_s)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"slip map values must be finite, got {values}")
        if self.cell_m <= 0.0 or self.x_m[1] <= self.x_m[0] or self.y_m[1] <= self.y_m[0]:
            raise ValueError(f"a slip map needs cell_m > 0 and x, y as [low, high], got "
                             f"cell_m {self.cell_m}, x {list(self.x_m)}, y {list(self.y_m)}")
        if self.columns * self.rows > 1_000_000:
            raise ValueError(f"a slip map of {self.columns} x {self.rows} cells is too large "
                             f"(at most 1,000,000: a larger cell_m or smaller bounds)")
        if self.period_s <= 0.0 or not 0.0 <= self.latency_s < self.period_s:
            raise ValueError(f"a slip map needs period_s > 0 and 0 <= latency_s < period_s, got "
                             f"{self.period_s}, {self.latency_s}")
        if self.drift_per_s < 0.0:
            raise ValueError(f"drift_per_s must be >= 0, got {self.drift_per_s}")

    @cached_property
    def columns(self) -> int:
        return max(1, math.ceil((self.x_m[1] - self.x_m[0]) / self.cell_m - 1e-9))

    @cached_property
    def rows(self) -> int:
        return max(1, math.ceil((self.y_m[1] - self.y_m[0]) / self.cell_m - 1e-9))

    @property
    def cells(self) -> int:
        return self.columns * self.rows

    def cell_of(self, x: Any, y: Any) -> Any:
        """The index (row-major: iy * columns + ix) of the cell holding (x, y), -1 outside (and
        for a coordinate that is not finite)."""
        if np.ndim(x) == 0 and np.ndim(y) == 0:  # one robot's: the same, without arrays
            fx = (float(x) - self.x_m[0]) / self.cell_m
            fy = (float(y) - self.y_m[0]) / self.cell_m
            if not (0.0 <= fx < self.columns and 0.0 <= fy < self.rows):
                return np.intp(-1)
            return np.intp(int(fy) * self.columns + int(fx))
        ix = np.floor((reals(x) - self.x_m[0]) / self.cell_m)
        iy = np.floor((reals(y) - self.y_m[0]) / self.cell_m)
        inside = (ix >= 0) & (ix < self.columns) & (iy >= 0) & (iy < self.rows)
        return np.where(inside, iy * self.columns + ix, -1.0).astype(np.intp)

    def centre(self, cell: Any) -> tuple[Any, Any]:
        """(x, y) [m] of the centre of ``cell``."""
        iy, ix = np.divmod(np.asarray(cell), self.columns)
        return (self.x_m[0] + (ix + 0.5) * self.cell_m, self.y_m[0] + (iy + 0.5) * self.cell_m)

    def same(self, other: MapGrid) -> bool:
        """Whether maps on ``other`` have this grid's cells (what a merge needs): the same cell
        size, origin and number of columns and rows."""
        return ((self.cell_m, self.x_m[0], self.y_m[0], self.columns, self.rows)
                == (other.cell_m, other.x_m[0], other.y_m[0], other.columns, other.rows))


class SlipMap(NamedTuple):
    """(..., C, 2) per cell and wheel side: the slip, its variance at ``stamp`` (inf: unknown)
    and the time it was measured [s] (-inf: never)."""

    slip: Any
    variance: Any
    stamp: Any


class MapVisit(NamedTuple):
    """What a robot carries of its visit to a cell (arrays (...,) and (..., 2) over wheels)."""

    cell: Any  # (...,) the cell of the visit, -1: none
    commanded: Any  # (..., 2) [m] the travel commanded at mu = 1 over the visit
    measured: Any  # (..., 2) [m] the ground travel measured over it
    prior: SlipMap  # (..., 2) what the cell held when the visit began (inf: nothing, or judged)
    distrust_s: Any  # (..., 2) [s] knowledge of the doubted slip measured before this is not
    #                  fed forward (-inf: all is trusted)
    doubted: Any  # (..., 2) the slip a newer measurement contradicted
    noise: Any  # (..., 2) [m^2] the noise of a wheel's measured travel at one pose (the latest)


class MapState(NamedTuple):
    """A robot's map and its visit."""

    map: SlipMap
    visit: MapVisit


def empty_map(grid: MapGrid, shape: tuple[int, ...] = ()) -> SlipMap:
    """A map that knows nothing, with leading dimensions ``shape``."""
    full = (*shape, grid.cells, 2)
    return SlipMap(np.ones(full), np.full(full, np.inf), np.full(full, -np.inf))


def first_state(grid: MapGrid, known: SlipMap | None = None, shape: tuple[int, ...] = ()
                ) -> MapState:
    """A robot's state before its first step: ``known`` (a saved map) or nothing, no visit."""
    m = empty_map(grid, shape) if known is None else SlipMap(*(np.array(np.broadcast_to(
        a, (*shape, grid.cells, 2)), dtype=float) for a in known))
    wheels = np.zeros((*shape, 2))
    visit = MapVisit(np.full(shape, -1, dtype=np.intp), wheels, wheels.copy(),
                     SlipMap(wheels + 1.0, wheels + np.inf, wheels - np.inf), wheels - np.inf,
                     wheels + 1.0, wheels + 0.0)
    return MapState(m, visit)


def known(m: SlipMap) -> Any:
    return np.isfinite(m.variance)


def aged(m: SlipMap, t_s: float, drift_per_s: float) -> Any:
    """The variance of ``m``'s knowledge at ``t_s``: grown since it was measured (unknown: inf)."""
    age = np.maximum(t_s - m.stamp, 0.0)
    with np.errstate(invalid="ignore"):
        grown = m.variance + (drift_per_s * m.slip) ** 2 * age
    return np.where(known(m), grown, np.inf)


def _rows(a: Any, cell: Any) -> Any:
    """``a`` (..., C, 2) at ``cell``, whose leading dimensions are ``a``'s, then any more:
    (..., E..., 2). Plain indexing over the flattened leading dimensions (cells < 0 read 0)."""
    lead, cells = a.shape[:-2], a.shape[-2]
    index = np.maximum(np.asarray(cell), 0)
    extra = index.shape[len(lead):]
    flat = np.reshape(a, (-1, cells, 2))
    rows = flat[np.arange(flat.shape[0])[:, None], np.reshape(index, (flat.shape[0], -1))]
    return np.reshape(rows, (*lead, *extra, 2))


def at(m: SlipMap, cell: Any) -> SlipMap:
    """(..., 2) what ``m`` holds at ``cell`` (...,), or at cells (..., E) of each: (..., E, 2);
    unknown outside the grid (-1)."""
    inside = (np.asarray(cell) >= 0)[..., None]
    return SlipMap(np.where(inside, _rows(m.slip, cell), 1.0),
                   np.where(inside, _rows(m.variance, cell), np.inf),
                   np.where(inside, _rows(m.stamp, cell), -np.inf))


def put(m: SlipMap, cell: Any, value: SlipMap, where: Any) -> SlipMap:
    """``m`` with ``value`` (..., 2) written at ``cell`` (...,) where ``where`` (..., 2) holds
    (a new map; ``m`` itself is not changed, nor copied where nothing is written)."""
    ok = np.asarray(where) & (np.asarray(cell) >= 0)[..., None]
    if not ok.any():
        return m
    old = at(m, cell)
    out = []
    for a, new, was in zip(m, value, old, strict=True):
        a = np.array(a)
        flat = a.reshape(-1, a.shape[-2], 2)
        rows = np.arange(flat.shape[0])
        flat[rows, np.reshape(np.maximum(np.asarray(cell), 0), -1)] = np.reshape(
            np.where(ok, new, was), (-1, 2))
        out.append(a)
    return SlipMap(*out)


def fuse(a_slip: Any, a_var: Any, b_slip: Any, b_var: Any) -> tuple[Any, Any]:
    """Inverse-variance fusion of two independent estimates (either may be unknown: inf)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        wa = np.where(np.isfinite(a_var), 1.0 / a_var, 0.0)
        wb = np.where(np.isfinite(b_var), 1.0 / b_var, 0.0)
        total = wa + wb
        slip = np.where(total > 0.0, (wa * a_slip + wb * b_slip) / total, a_slip)
        var = np.where(total > 0.0, 1.0 / total, np.inf)
    return slip, var


def agree(a_slip: Any, a_var: Any, b_slip: Any, b_var: Any) -> Any:
    """Whether two slips agree: within three standard deviations of their difference, or
    :data:`MAP_TOLERANCE` of the first."""
    with np.errstate(invalid="ignore"):
        limit = SIGMAS * np.sqrt(a_var + b_var) + MAP_TOLERANCE * np.abs(a_slip)
        return np.abs(a_slip - b_slip) <= limit


def visit_slip(visit: MapVisit, wheel_variance: Any) -> tuple[Any, Any]:
    """(..., 2) the slip C/G of a visit and its variance (inf where the visit says nothing:
    no travel commanded, or the ground travelling against the command)."""
    c, g = visit.commanded, visit.measured
    ok = (np.abs(c) > 1e-9) & (g * c > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        slip = np.where(ok, c / np.where(ok, g, 1.0), 1.0)
        inverse_var = 2.0 * wheel_variance / np.where(ok, c * c, 1.0)
        var = inverse_var * slip**4 + (MODEL_RELATIVE_STD * slip) ** 2
    return slip, np.where(ok, var, np.inf)


def record(state: MapState, pose: ArrayLike, counted: Any, commanded: Any, measured: Any,
           wheel_variance: Any, t_s: float, grid: MapGrid,
           bounds: tuple[float, float] | None = None) -> MapState:
    """The state after a period that ended at ``pose`` (the module doc, "What a robot writes"):
    ``counted`` (...,) whether the period counts (the identifier learnt from it), ``commanded``
    and ``measured`` (..., 2) its travel (:func:`formation_core.adaptation.period_travel`),
    ``wheel_variance`` (..., 2) [m^2] the noise of a wheel's measured travel at one pose.

    While the visit goes on its sums grow, and its cell is written when it is read (the map is
    published, the robot crosses into another cell: :func:`settle`); a visit that ends (another
    cell, or a period that does not count) is written at once, and the next begins with what its
    cell holds then as its prior."""
    x, y, _ = components(pose)
    cell = grid.cell_of(x, y)
    v = state.visit
    going_on = np.asarray(counted) & (cell == v.cell) & (cell >= 0)
    noise = wheel_variance + 0.0 * v.noise
    if going_on.all():
        return MapState(state.map, v._replace(commanded=v.commanded + commanded,
                                               measured=v.measured + measured, noise=noise))
    ended = settle(state, t_s, grid, ~going_on, bounds)
    on = going_on[..., None]
    now = at(ended.map, cell)
    prior = SlipMap(*(np.where(on, p, n) for p, n in zip(ended.visit.prior, now, strict=True)))
    return MapState(ended.map, ended.visit._replace(
        cell=cell, commanded=np.where(on, v.commanded + commanded, 0.0),
        measured=np.where(on, v.measured + measured, 0.0), prior=prior, noise=noise))


def settle(state: MapState, t_s: float, grid: MapGrid, where: Any = True,
           bounds: tuple[float, float] | None = None) -> MapState:
    """The state with its visit's evidence written into the visit's cell at ``t_s`` (where
    ``where`` (...,) holds): the visit's slip fused with the cell's prior (inverse-variance), or
    alone where there was none or where it contradicts it (the robot's own evidence wins, and it
    doubts the contradicted slip's older knowledge); a visit that matches old knowledge of a
    doubted slip ends the doubt. Written only from :data:`WRITE_RELATIVE_STD` on; writing again
    later recomputes the same fusion with more evidence (nothing is counted twice). With
    ``bounds`` (the robot's slip bounds), a value outside them is not written (a visit of a
    stuck or lifted wheel: a neighbour would refuse the whole map for it)."""
    v = state.visit
    mask = (np.asarray(where) & (np.asarray(v.cell) >= 0))[..., None]
    slip, var = visit_slip(v, v.noise)
    prior = v.prior
    prior_var = aged(prior, t_s, grid.drift_per_s)
    decisive = var < (DECISIVE_RELATIVE_STD * slip) ** 2
    matched = agree(slip, var, prior.slip, prior_var)
    contradicts = mask & decisive & np.isfinite(prior_var) & ~matched
    confirms = (mask & decisive & np.isfinite(prior_var) & matched
                & (prior.stamp < v.distrust_s) & agree(prior.slip, prior_var, v.doubted, 0.0))
    fused_slip, fused_var = fuse(prior.slip, prior_var, slip, var)
    alone = contradicts | ~np.isfinite(prior_var)
    value = SlipMap(np.where(alone, slip, fused_slip), np.where(alone, var, fused_var),
                    np.zeros_like(slip) + t_s)
    writes = mask & (var < (WRITE_RELATIVE_STD * slip) ** 2)
    if bounds is not None:
        writes = writes & (value.slip >= bounds[0]) & (value.slip <= bounds[1])
    distrust = np.where(contradicts, t_s, np.where(confirms, -np.inf, v.distrust_s))
    doubted = np.where(contradicts, prior.slip, v.doubted)
    # a judged visit's prior is gone: it is the cell's own from now on (judged once)
    judged = SlipMap(*(np.where(contradicts, u, p) for u, p in zip(
        (prior.slip * 0.0 + 1.0, prior.slip * 0.0 + np.inf, prior.slip * 0.0 - np.inf),
        prior, strict=True)))
    return MapState(put(state.map, v.cell, value, writes),
                    v._replace(prior=judged, distrust_s=distrust, doubted=doubted))


def merge(mine: SlipMap, theirs: SlipMap, t_s: float, drift_per_s: float) -> SlipMap:
    """``mine`` with a neighbour's map merged in (the module doc, "What a robot merges")."""
    return _merged(mine, theirs, t_s, drift_per_s)[0]


def _merged(mine: SlipMap, theirs: SlipMap, t_s: float, drift_per_s: float) -> tuple[SlipMap, Any]:
    """:func:`merge`, and where a newer measurement of theirs contradicted one of mine."""
    pa, pb = aged(mine, t_s, drift_per_s), aged(theirs, t_s, drift_per_s)
    ka, kb = np.isfinite(pa), np.isfinite(pb)
    both = ka & kb
    consistent = both & agree(mine.slip, pa, theirs.slip, pb)
    mean, _ = fuse(mine.slip, pa, theirs.slip, pb)
    better = np.where(both, pb < pa, kb)  # theirs is the more certain (or the only) one
    newer = theirs.stamp > mine.stamp
    take = np.where(consistent, better, np.where(both, newer, kb))
    slip = np.where(consistent, mean, np.where(take, theirs.slip, mine.slip))
    merged = SlipMap(slip, np.where(take, theirs.variance, mine.variance),
                     np.where(take, theirs.stamp, mine.stamp))
    return merged, both & ~consistent & newer


def merge_into(state: MapState, theirs: SlipMap, t_s: float, drift_per_s: float) -> MapState:
    """A robot's state with a neighbour's map merged in. Where a newer measurement of theirs
    contradicts a cell of its map, the robot distrusts its older knowledge of that cell's slip,
    as it does when its own evidence contradicts a cell (:func:`record`)."""
    merged, contradicted = _merged(state.map, theirs, t_s, drift_per_s)
    any_cell = contradicted.any(axis=-2)  # (..., 2) per wheel side
    first = np.argmax(contradicted, axis=-2)[..., None, :]
    value = np.take_along_axis(state.map.slip, first, axis=-2)[..., 0, :]
    v = state.visit
    return MapState(merged, v._replace(distrust_s=np.where(any_cell, t_s, v.distrust_s),
                                       doubted=np.where(any_cell, value, v.doubted)))


class Fed(NamedTuple):
    """What :func:`feed_forward` gives: the blended estimate (..., 2), where it blended (..., 2),
    and the blend's variance (..., 2) (the filter restarts from it)."""

    slip_estimate: Any
    fed: Any
    variance: Any


class Crossing(NamedTuple):
    """Where a robot crosses from one cell into another (:func:`crossing`): (...,) whether it
    does, the cell it comes from and the one it goes into."""

    crossing: Any
    src: Any
    dst: Any


def crossing(pose: ArrayLike, v: Any, lead_s: Any, grid: MapGrid, previous_cell: Any = -1
             ) -> Crossing:
    """The crossing a robot at ``pose`` driving at ``v`` makes: into the cell its centre will be
    in ``lead_s`` ahead (half the control period: the command is held over it; the distance is
    that of a few millimetres, taken straight), or, where that is its cell, the one it is in now
    if it was in ``previous_cell`` at the last step (it crossed in the second half of the last
    period)."""
    x, y, theta = components(pose)
    here = grid.cell_of(x, y)
    reach = v * lead_s
    ahead = grid.cell_of(x + reach * np.cos(theta), y + reach * np.sin(theta))
    previous = np.asarray(previous_cell)
    soon = (ahead != here) & (ahead >= 0)
    entered = ~soon & (previous != here) & (previous >= 0) & (here >= 0)
    return Crossing(soon | entered, np.where(soon, here, previous), np.where(soon, ahead, here))


def feed_forward(state: MapState, slip_estimate: ArrayLike, slip_variance: Any, where: Crossing,
                 t_s: float, grid: MapGrid, estimate_before: ArrayLike | None = None) -> Fed:
    """Each wheel's estimate blended with the map's value of the cell the robot crosses into
    (module doc; ``where``: :func:`crossing`, on a map whose visit is written: :func:`settle`).
    ``estimate_before``: the estimate before this step's learning (what is compared with the
    cell it came from; the period of the crossing is a mix of two grounds). A crossing seen at
    both steps is blended once: after the first, the estimate no longer agrees with the cell it
    came from. Where the map does not know the cell crossed into, the crossing beside it is
    asked (:func:`beside`)."""
    mu = reals(slip_estimate)
    before = mu if estimate_before is None else reals(estimate_before)
    src, dst = where.src, where.dst
    crossing = np.asarray(where.crossing)[..., None]
    sides = side_cells(src, dst, grid)
    got, p = trusted(state, np.stack([src, dst, *sides], axis=-1), t_s, grid)
    cur, nxt = SlipMap(*(a[..., 0, :] for a in got)), SlipMap(*(a[..., 1, :] for a in got))
    p_cur, p_next = p[..., 0, :], p[..., 1, :]
    side, p_side = beside(cur, p_cur, before, slip_variance,
                          SlipMap(*(a[..., 2:, :] for a in got)), p[..., 2:, :])
    use_side = ~np.isfinite(p_next) & np.isfinite(p_side)
    nxt_slip = np.where(use_side, side, nxt.slip)
    p_next = np.where(use_side, p_side, p_next)
    with np.errstate(invalid="ignore"):
        real_step = (np.abs(nxt_slip - cur.slip) > SIGMAS * np.sqrt(p_next + p_cur)
                     + MAP_STEP * np.abs(cur.slip))
        from_here = np.isfinite(p_cur) & real_step & agree(before, slip_variance, cur.slip, p_cur)
        new_to_me = (~np.isfinite(p_cur)
                     & (np.abs(nxt_slip - mu) > SIGMAS * np.sqrt(p_next + slip_variance)
                        + MAP_STEP * np.abs(mu)))
    fed = crossing & np.isfinite(p_next) & (from_here | new_to_me)
    jump = slip_variance + (JUMP_RELATIVE_STD * mu) ** 2
    p_fed = np.where(fed, p_next, 1.0)
    w = np.where(fed, jump / (jump + p_fed), 0.0)
    blended = mu + w * (nxt_slip - mu)
    return Fed(np.where(fed, blended, mu), fed, np.where(fed, w * p_fed, slip_variance))


def trusted(state: MapState, cell: Any, t_s: float, grid: MapGrid) -> tuple[SlipMap, Any]:
    """What the map holds at ``cell`` (...,) or cells (..., E) and its variance at ``t_s``, inf
    where it is unknown or doubted: a slip like the one a newer measurement contradicted,
    measured before that (:attr:`MapVisit.distrust_s`, :attr:`MapVisit.doubted`)."""
    got = at(state.map, cell)
    variance = aged(got, t_s, grid.drift_per_s)
    more = np.ndim(cell) - np.ndim(state.visit.cell)  # the cells' own axis, if any
    distrust, doubted_slip = (np.expand_dims(a, -2) if more else a
                              for a in (state.visit.distrust_s, state.visit.doubted))
    doubted = (got.stamp < distrust) & agree(got.slip, variance, doubted_slip, 0.0)
    return got, np.where(doubted, np.inf, variance)


SIDEWAYS_RELATIVE_STD = 0.03  # a crossing one cell over, taken for this one: its std grows by this


def side_cells(src: Any, dst: Any, grid: MapGrid) -> tuple[Any, Any, Any, Any]:
    """The crossings one cell to either side of a crossing from ``src`` into ``dst`` (edge
    neighbours), perpendicular to it: (near, far) on one side, then on the other (-1: none)."""
    sy, sx = np.divmod(np.asarray(src), grid.columns)
    dy, dx = np.divmod(np.asarray(dst), grid.columns)
    step_x, step_y = dx - sx, dy - sy
    adjacent = (np.abs(step_x) + np.abs(step_y) == 1) & (np.asarray(src) >= 0) & (np.asarray(dst) >= 0)
    out = []
    for sign in (1, -1):
        ox, oy = sign * step_y, sign * step_x  # perpendicular to the crossing
        inside = (adjacent & (sx + ox >= 0) & (sx + ox < grid.columns) & (sy + oy >= 0)
                  & (sy + oy < grid.rows) & (dx + ox >= 0) & (dx + ox < grid.columns)
                  & (dy + oy >= 0) & (dy + oy < grid.rows))
        out += [np.where(inside, (sy + oy) * grid.columns + sx + ox, -1),
                np.where(inside, (dy + oy) * grid.columns + dx + ox, -1)]
    return out[0], out[1], out[2], out[3]


def beside(cur: SlipMap, p_cur: Any, before: Any, variance: Any, sides: SlipMap,
           p_sides: Any) -> tuple[Any, Any]:
    """The slip beyond a crossing learnt from the parallel crossing one cell to either side
    (:func:`side_cells`; ``sides`` and ``p_sides`` (..., 4, 2) what the map holds there and its
    trusted variance): where the map knows both cells of that crossing and its near cell agrees
    with the crossing's own near cell (``cur``, or, unknown, with the robot's estimate
    ``before``), its far cell is taken, its variance grown by :data:`SIDEWAYS_RELATIVE_STD` (a
    patch's edge runs on beside a robot's path). Returns the slip and its variance (inf: no such
    crossing), the more certain side of the two."""
    near_slip = np.where(np.isfinite(p_cur), cur.slip, before)
    near_var = np.where(np.isfinite(p_cur), p_cur, variance)
    best_slip, best_var = np.ones_like(near_slip), np.full_like(near_slip, np.inf)
    for k in (0, 2):
        a, pa = sides.slip[..., k, :], p_sides[..., k, :]
        b, pb = sides.slip[..., k + 1, :], p_sides[..., k + 1, :]
        ok = np.isfinite(pa) & np.isfinite(pb) & agree(near_slip, near_var, a, pa)
        pb = np.where(ok, pb + (SIDEWAYS_RELATIVE_STD * b) ** 2, np.inf)
        better = pb < best_var
        best_slip, best_var = np.where(better, b, best_slip), np.where(better, pb, best_var)
    return best_slip, best_var


def publishes(last_s: float, t_s: float, grid: MapGrid) -> bool:
    """Whether a robot whose last map was published at ``last_s`` (-inf: never) publishes at its
    step at ``t_s``: at its first step of each period of ``grid.period_s`` (periods counted from
    t = 0, so that every robot of a swarm publishes at the same ticks)."""
    window = math.floor(t_s / grid.period_s + 1e-9)
    return not math.isfinite(last_s) or window > math.floor(last_s / grid.period_s + 1e-9)


def due(stamp_s: float, t_s: float, grid: MapGrid) -> bool:
    """Whether a neighbour's map stamped ``stamp_s`` is merged at a step at ``t_s``."""
    return t_s >= stamp_s + grid.latency_s - 1e-9


# -- a map as cells (messages, files) ------------------------------------------------------------


class Cells(NamedTuple):
    """A map's known cells as rows: index (K,), and (K, 2) slip, variance, measured time [s]."""

    index: Any
    slip: Any
    variance: Any
    stamp: Any


def cells_of(m: SlipMap) -> Cells:
    """The cells of a robot's map (C, 2) that either wheel side knows, in increasing index."""
    index = np.flatnonzero(known(m).any(axis=-1))
    return Cells(index, m.slip[index], m.variance[index], m.stamp[index])


def map_of(cells: Cells, grid: MapGrid) -> SlipMap:
    """A robot's map (C, 2) holding ``cells`` (checked: :func:`cells_problem`)."""
    m = empty_map(grid)
    index = np.asarray(cells.index, dtype=np.intp)
    for full, rows in zip(m, (cells.slip, cells.variance, cells.stamp), strict=True):
        full[index] = rows
    unknown = ~np.isfinite(m.variance)
    return SlipMap(np.where(unknown, 1.0, m.slip), m.variance, np.where(unknown, -np.inf, m.stamp))


def cells_problem(cells: Cells, grid: MapGrid, bounds: tuple[float, float],
                  latest_s: float) -> str | None:
    """Why ``cells`` cannot be merged into a map on ``grid`` (None: they can): indices out of the
    grid or not increasing, arrays of unequal length, a slip not finite or outside ``bounds``
    (the robot's slip bounds), a variance negative or NaN, a known side measured at a time not
    finite or after ``latest_s`` (the map's own stamp)."""
    index = np.asarray(cells.index)
    n = index.shape[0]
    arrays = [np.asarray(a, dtype=float) for a in (cells.slip, cells.variance, cells.stamp)]
    if any(a.shape != (n, 2) for a in arrays):
        return "its cell arrays differ in length"
    if n and (index.min() < 0 or index.max() >= grid.cells or np.any(np.diff(index) <= 0)):
        return f"its cell indices are not increasing within the grid's {grid.cells} cells"
    slip, variance, stamp = arrays
    side = np.isfinite(variance)
    if np.isnan(variance).any() or (variance < 0.0).any():
        return "a variance is negative or NaN"
    if not side.any(axis=-1).all():
        return "a cell is listed that neither side knows"
    low, high = bounds
    if not (np.isfinite(slip[side]).all() and (slip[side] >= low).all()
            and (slip[side] <= high).all()):
        return f"a slip is not finite or outside the slip bounds [{low:g}, {high:g}]"
    if not (np.isfinite(stamp[side]).all() and (stamp[side] <= latest_s + 1e-9).all()):
        return "a cell was measured at a time not finite or after the map's stamp"
    return None
