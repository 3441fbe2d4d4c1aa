"""Unicycle kinematics, the wheel map and the per-wheel slip model (SPEC section 1).

Wheel 1 is the left wheel, wheel 2 the right one. The slip ratio of wheel k is
``mu_k = u_k / u_sk``: the commanded wheel speed over the wheel speed that turns into ground
motion (1 = no slip, > 1 = the wheel spins more than it rolls). The body velocities are

    v     = (r / 2)  * (u_1 / mu_1 + u_2 / mu_2)
    omega = (r / 2R) * (u_2 / mu_2 - u_1 / mu_1)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import wrap_angle

FloatArray = NDArray[np.float64]


class KinematicsError(ValueError):
    """A physically meaningless wheel or slip parameter."""


@dataclass(frozen=True)
class WheelGeometry:
    """Differential-drive geometry.

    radius_m (float) [m]: wheel radius r.
    half_track_m (float) [m]: distance R from each wheel to the body centre.
    max_wheel_speed_rad_s (float) [rad/s]: limit on |u_k| (inf for none).
    """

    radius_m: float
    half_track_m: float
    max_wheel_speed_rad_s: float = float("inf")

    def __post_init__(self) -> None:
        for name in ("radius_m", "half_track_m", "max_wheel_speed_rad_s"):
            value = getattr(self, name)
            if not value > 0.0:
                raise KinematicsError(f"{name} must be > 0, got {value!r}")


def body_to_wheels(v: float, omega: float, geometry: WheelGeometry) -> FloatArray:
    """No-slip inverse: wheel speeds (u_1, u_2) [rad/s] that give (v [m/s], omega [rad/s])."""
    r, big_r = geometry.radius_m, geometry.half_track_m
    return np.array([(v - big_r * omega) / r, (v + big_r * omega) / r])


def wheels_to_body(
    wheel_speeds: ArrayLike, geometry: WheelGeometry, slip_ratios: ArrayLike = (1.0, 1.0)
) -> tuple[float, float]:
    """Body velocities (v [m/s], omega [rad/s]) of wheel speeds ``(u_1, u_2)`` under slip ``mu``."""
    u = np.asarray(wheel_speeds, dtype=float)
    mu = np.asarray(slip_ratios, dtype=float)
    rolled = u / mu
    r, big_r = geometry.radius_m, geometry.half_track_m
    v = 0.5 * r * (rolled[0] + rolled[1])
    omega = 0.5 * r / big_r * (rolled[1] - rolled[0])
    return float(v), float(omega)


def compensated_twist(
    v_desired: float, omega_desired: float, slip_estimate: ArrayLike, geometry: WheelGeometry
) -> tuple[float, float]:
    """Twist that carries the slip-compensated wheel commands ``u_k = mu_hat_k * nominal_k``.

    The plant maps a twist back to wheel speeds with the same r and R (the no-slip inverse),
    so publishing this twist makes the wheels spin at exactly ``mu_hat_k * nominal_k`` (SPEC 1).
    """
    wheels = np.asarray(slip_estimate, dtype=float) * body_to_wheels(
        v_desired, omega_desired, geometry
    )
    return wheels_to_body(wheels, geometry)


def clamp_wheel_speeds(wheel_speeds: ArrayLike, limit_rad_s: float) -> tuple[FloatArray, bool]:
    """Scale both wheel speeds by one factor so that neither exceeds ``limit_rad_s``.

    Scaling both (rather than clipping each) keeps the path curvature the controller asked for.
    Returns the limited speeds and whether a limit was applied.
    """
    u = np.asarray(wheel_speeds, dtype=float)
    peak = float(np.max(np.abs(u)))
    if peak <= limit_rad_s:
        return u.copy(), False
    return u * (limit_rad_s / peak), True


def unicycle_step(pose: ArrayLike, v: float, omega: float, dt: float) -> FloatArray:
    """Exact pose after ``dt`` [s] at constant (v, omega): an arc, or a segment when omega = 0.

    pose is (x [m], y [m], theta [rad]); the returned theta is wrapped to (-pi, pi].
    """
    x, y, theta = (float(c) for c in np.asarray(pose, dtype=float))
    dtheta = omega * dt
    if abs(dtheta) < 1e-9:
        # Second-order series of the arc: exact to machine precision at this size.
        mid = theta + 0.5 * dtheta
        x += v * dt * np.cos(mid)
        y += v * dt * np.sin(mid)
    else:
        radius = v / omega
        x += radius * (np.sin(theta + dtheta) - np.sin(theta))
        y -= radius * (np.cos(theta + dtheta) - np.cos(theta))
    return np.array([x, y, wrap_angle(theta + dtheta)])


class SlipField(Protocol):
    """Where and when the wheels slip: the true slip ratios a plant applies.

    A field may vary with time and position (ground patches, ramps); the plant samples it at the
    start of each internal integration step.
    """

    def ratios(self, t: float, x: float, y: float) -> tuple[float, float]:
        """True (mu_1, mu_2) at time ``t`` [s] and position (x, y) [m]."""
        ...


@dataclass(frozen=True)
class ConstantSlip:
    """The paper's assumption: unknown but constant slip ratios (left, right)."""

    left: float = 1.0
    right: float = 1.0

    def __post_init__(self) -> None:
        for name in ("left", "right"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise KinematicsError(f"slip ratio {name} must be finite and > 0, got {value!r}")

    def ratios(self, t: float, x: float, y: float) -> tuple[float, float]:
        return self.left, self.right


@dataclass
class PlantState:
    """Mutable integration state of one simulated robot (owned by the sim node)."""

    pose: FloatArray
    time_s: float
    v: float = 0.0
    omega: float = 0.0


def integrate_plant(
    state: PlantState,
    wheel_speeds: ArrayLike,
    slip: SlipField,
    geometry: WheelGeometry,
    until_s: float,
    max_substep_s: float,
) -> PlantState:
    """Advance ``state`` to ``until_s`` holding ``wheel_speeds`` constant.

    The interval is cut into substeps of at most ``max_substep_s``; in each the slip is sampled at
    its start and the pose moves along the exact arc, so the result is exact whenever the slip is
    constant over a substep. Returns a new state; ``state`` is not modified.
    """
    pose = np.array(state.pose, dtype=float)
    t = state.time_s
    v, omega = state.v, state.omega
    remaining = until_s - t
    if remaining <= 0.0:
        return PlantState(pose=pose, time_s=t, v=v, omega=omega)
    steps = max(1, int(np.ceil(remaining / max_substep_s - 1e-12)))
    dt = remaining / steps
    for _ in range(steps):
        mu = slip.ratios(t, pose[0], pose[1])
        v, omega = wheels_to_body(wheel_speeds, geometry, mu)
        pose = unicycle_step(pose, v, omega, dt)
        t += dt
    return PlantState(pose=pose, time_s=until_s, v=v, omega=omega)
