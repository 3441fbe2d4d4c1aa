"""Velocity profiles of the virtual reference robot R_r (SPEC 2 and 5) and its integration."""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import cos, sign, sin
from formation_core.kinematics import unicycle_step_one


class ProfileKind(str, Enum):
    """Shapes of v_r(t), omega_r(t) a topology file can ask for."""

    COSINE = "cosine"  # v = v_offset + v_amp cos(v_freq t); omega likewise (paper Part 1)
    CONSTANT = "constant"  # v = v_offset, omega = w_offset
    TRIANGLE = "triangle"  # omega = s(t), v = v_amp |s(t)|, s = sin t / (1 + cos^2 t) (Part 2)


@dataclass(frozen=True)
class VelocityProfile:
    """A known reference velocity profile; lengths in m, angles in rad, time in s."""

    kind: ProfileKind = ProfileKind.COSINE
    v_amp: float = 0.0
    v_freq: float = 0.0
    v_offset: float = 0.0
    w_amp: float = 0.0
    w_freq: float = 0.0
    w_offset: float = 0.0

    def evaluate(self, t: float) -> tuple[float, float, float, float]:
        """(v_r [m/s], omega_r [rad/s], dv_r/dt [m/s^2], domega_r/dt [rad/s^2]) at time t."""
        if self.kind is ProfileKind.COSINE:
            v = self.v_offset + self.v_amp * cos(self.v_freq * t)
            w = self.w_offset + self.w_amp * cos(self.w_freq * t)
            v_dot = -self.v_amp * self.v_freq * sin(self.v_freq * t)
            w_dot = -self.w_amp * self.w_freq * sin(self.w_freq * t)
            return float(v), float(w), float(v_dot), float(w_dot)
        if self.kind is ProfileKind.CONSTANT:
            return self.v_offset, self.w_offset, 0.0, 0.0
        # TRIANGLE: s(t) = sin t / (1 + cos^2 t); s' = cos t (1 + cos^2 t + 2 sin^2 t) / (1 + cos^2 t)^2
        s, c = sin(t), cos(t)
        den = 1.0 + c * c
        shape = s / den
        shape_dot = c * (den + 2.0 * s * s) / (den * den)
        v = self.v_offset + self.v_amp * abs(shape)
        v_dot = self.v_amp * sign(shape) * shape_dot
        w = self.w_offset + self.w_amp * shape
        w_dot = self.w_amp * shape_dot
        return float(v), float(w), float(v_dot), float(w_dot)


def integrate_reference(
    pose: ArrayLike, profile: VelocityProfile, t0: float, t1: float, max_substep_s: float = 1e-3
) -> NDArray[np.float64]:
    """Pose of R_r at ``t1`` given its pose at ``t0``.

    Each substep moves along the exact arc of the velocities at the substep's midpoint
    (second order in the substep; global error ~1e-7 m at the default 1 ms).
    """
    out = np.asarray(pose, dtype=float).copy()
    span = t1 - t0
    if span <= 0.0:
        return out
    steps = max(1, int(np.ceil(span / max_substep_s - 1e-12)))
    dt = span / steps
    x, y, theta = (float(c) for c in out)
    for k in range(steps):  # on floats: numpy's cost per call would be most of the time
        v, w, _, _ = profile.evaluate(t0 + (k + 0.5) * dt)
        x, y, theta = unicycle_step_one(x, y, theta, v, w, dt)
    return np.array([x, y, theta])
