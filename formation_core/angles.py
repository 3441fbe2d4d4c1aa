"""Angle helpers shared by every law."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap ``angle`` [rad] to the interval (-pi, pi].

    Works element-wise on arrays and returns a float for a scalar input.
    """
    a = np.asarray(angle, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    if wrapped.ndim == 0:
        return float(wrapped)
    return wrapped


def yaw_from_quaternion(qz: float, qw: float, qx: float = 0.0, qy: float = 0.0) -> float:
    """Yaw [rad] of a unit quaternion (REP-103, z up)."""
    return float(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about z."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, float(np.sin(half)), float(np.cos(half))
