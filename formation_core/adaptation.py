"""Per-wheel slip adaptation shared by the leader and follower laws (SPEC 2 eq. 37, SPEC 4)."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import reals


def check_adaptation(adaptation_gain: tuple[float, float], slip_bounds: tuple[float, float]) -> None:
    """Raise ValueError unless every beta_k > 0 and 0 < low < high."""
    if min(adaptation_gain) <= 0.0:
        raise ValueError(f"adaptation_gain must be > 0, got {adaptation_gain!r}")
    low, high = slip_bounds
    if not 0.0 < low < high:
        raise ValueError(f"slip_bounds must satisfy 0 < low < high, got {slip_bounds!r}")


def update_slip_estimate(
    slip_estimate: ArrayLike, slip_rate: ArrayLike, dt: float, bounds: tuple[float, float]
) -> NDArray[np.float64]:
    """One step of the slip update with projection onto ``bounds``.

    Clipping the Euler step is the discrete projection operator: it never moves the estimate away
    from a true slip that lies inside the bounds, so V2 keeps its non-increasing property.
    """
    stepped = reals(slip_estimate) + dt * reals(slip_rate)
    return np.clip(stepped, bounds[0], bounds[1])


def adapts_at(error: ArrayLike, max_error_m: float) -> bool:
    """Whether the slip estimate may adapt at tracking error ``error`` (x_e, y_e, ...): not while
    the position error exceeds ``max_error_m`` (0: always adapts).

    A robust modification beyond the paper, of the dead-zone kind: far from its target a robot is
    dominated by the transient (a rejoin after a dropout, a big formation switch), saturates, and
    the gradient law would read the gap as slip and wind the estimate up against its bounds. V2's
    guarantee holds wherever the law adapts; frozen, the estimate simply keeps its last value.
    """
    if max_error_m <= 0.0:
        return True
    e = np.asarray(error, dtype=float)
    return bool(np.hypot(e[0], e[1]) <= max_error_m)
