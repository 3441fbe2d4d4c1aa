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
