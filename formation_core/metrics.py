"""Metrics over sampled trajectories (SPEC 6). Pure functions over arrays; times in s."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import reals

FloatArray = NDArray[np.float64]


def rmse(errors: ArrayLike) -> float:
    """Root mean square of error magnitudes (NaN for no samples)."""
    e = np.asarray(errors, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def position_error(xy: ArrayLike, xy_ref: ArrayLike) -> FloatArray:
    """|p - p_ref| row by row for (n, 2) arrays [m] (or (..., 2): the last axis is x, y)."""
    d = reals(xy) - reals(xy_ref)
    return np.hypot(d[..., 0], d[..., 1])


def resample(
    t_query: ArrayLike, t: ArrayLike, values: ArrayLike, angle_columns: tuple[int, ...] = ()
) -> FloatArray:
    """Linear interpolation of ``values`` (n, k) sampled at ``t`` onto ``t_query``.

    Columns in ``angle_columns`` are unwrapped before and wrapped after interpolation.
    """
    tq = np.asarray(t_query, dtype=float)
    tt = np.asarray(t, dtype=float)
    v = np.array(values, dtype=float, copy=True)
    if v.ndim == 1:
        v = v[:, None]
    out = np.empty((tq.size, v.shape[1]))
    for c in range(v.shape[1]):
        col = np.unwrap(v[:, c]) if c in angle_columns else v[:, c]
        out[:, c] = np.interp(tq, tt, col)
        if c in angle_columns:
            out[:, c] = np.pi - np.mod(np.pi - out[:, c], 2.0 * np.pi)
    return out


def settling_time(t: ArrayLike, error: ArrayLike, threshold: float) -> float | None:
    """First time after which ``|error|`` stays at or below ``threshold`` (None if it never does)."""
    tt = np.asarray(t, dtype=float)
    outside = np.flatnonzero(np.abs(np.asarray(error, dtype=float)) > threshold)
    if outside.size == 0:
        return float(tt[0]) if tt.size else None
    last = outside[-1]
    return float(tt[last + 1]) if last + 1 < tt.size else None
