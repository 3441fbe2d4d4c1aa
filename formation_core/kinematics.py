"""Unicycle kinematics, the wheel map and the per-wheel slip model (SPEC section 1).

Wheel 1 is the left wheel, wheel 2 the right one. The slip ratio of wheel k is
``mu_k = u_k / u_sk``: the commanded wheel speed over the wheel speed that turns into ground
motion (1 = no slip, > 1 = the wheel spins more than it rolls). The body velocities are

    v     = (r / 2)  * (u_1 / mu_1 + u_2 / mu_2)
    omega = (r / 2R) * (u_2 / mu_2 - u_1 / mu_1)
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.angles import (
    FloatArray,
    Real,
    RealResult,
    components,
    cos,
    is_batch,
    real,
    reals,
    sin,
    stack_last,
    wrap_angle,
)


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


def body_to_wheels(v: Real, omega: Real, geometry: WheelGeometry) -> FloatArray:
    """No-slip inverse: wheel speeds (u_1, u_2) [rad/s] that give (v [m/s], omega [rad/s]).

    Scalars give shape (2,); arrays of shape (...) give (..., 2).
    """
    r, big_r = geometry.radius_m, geometry.half_track_m
    return stack_last((v - big_r * omega) / r, (v + big_r * omega) / r)


def wheels_to_body(
    wheel_speeds: ArrayLike, geometry: WheelGeometry, slip_ratios: ArrayLike = (1.0, 1.0)
) -> tuple[RealResult, RealResult]:
    """Body velocities (v [m/s], omega [rad/s]) of wheel speeds ``(u_1, u_2)`` under slip ``mu``.

    Wheel speeds and slip ratios have the wheel axis last; leading dimensions broadcast.
    """
    u = reals(wheel_speeds)
    mu = reals(slip_ratios)
    left, right = components(u / mu)
    v, omega = _body_twist(left, right, geometry)
    return real(v), real(omega)


def _body_twist(left: Real, right: Real, geometry: WheelGeometry
                ) -> tuple[RealResult, RealResult]:
    """(v, omega) of the ground speeds of the wheels, u_k / mu_k (floats or arrays)."""
    r, big_r = geometry.radius_m, geometry.half_track_m
    return 0.5 * r * (left + right), 0.5 * r / big_r * (right - left)


def compensated_twist(
    v_desired: Real, omega_desired: Real, slip_estimate: ArrayLike, geometry: WheelGeometry
) -> tuple[RealResult, RealResult]:
    """Twist that carries the slip-compensated wheel commands ``u_k = mu_hat_k * nominal_k``.

    The plant maps a twist back to wheel speeds with the same r and R (the no-slip inverse),
    so publishing this twist makes the wheels spin at exactly ``mu_hat_k * nominal_k`` (SPEC 1).
    """
    wheels = reals(slip_estimate) * body_to_wheels(
        v_desired, omega_desired, geometry
    )
    return wheels_to_body(wheels, geometry)


def clamp_wheel_speeds(
    wheel_speeds: ArrayLike, limit_rad_s: Real
) -> tuple[FloatArray, bool | NDArray[np.bool_]]:
    """Scale both wheel speeds by one factor so that neither exceeds ``limit_rad_s``.

    Scaling both (rather than clipping each) keeps the path curvature the controller asked for.
    Returns the limited speeds and whether a limit was applied (per robot for a batch, whose
    wheel axis is last).
    """
    u = reals(wheel_speeds)
    if u.ndim == 1:
        speeds = u.tolist()  # one robot: floats, numpy's reductions cost more than the work
        peak = math.nan if any(map(math.isnan, speeds)) else max(map(abs, speeds))
        if peak <= limit_rad_s:
            return u.copy(), False
        return u * (limit_rad_s / peak), True
    peak = np.max(np.abs(u), axis=-1)
    limited = ~(peak <= limit_rad_s)
    scale = np.where(limited, limit_rad_s / np.where(limited, peak, 1.0), 1.0)
    return u * scale[..., None], limited


def plant_wheels(v: Real, omega: Real, geometry: WheelGeometry) -> FloatArray:
    """The wheel speeds a plant applies for a commanded twist: the no-slip inverse, clamped
    (:func:`clamp_wheel_speeds`) to the robot's limit."""
    limited, _ = clamp_wheel_speeds(body_to_wheels(v, omega, geometry),
                                    geometry.max_wheel_speed_rad_s)
    return limited


def _arc(x: Real, y: Real, theta: Real, end: Real, radius: Real) -> tuple[RealResult, RealResult]:
    """Position after turning from heading ``theta`` to ``end`` on a circle of signed radius."""
    return x + radius * (sin(end) - sin(theta)), y - radius * (cos(end) - cos(theta))


def _segment(x: Real, y: Real, mid: Real, length: Real) -> tuple[RealResult, RealResult]:
    """Position after a straight ``length`` at heading ``mid``: the arc's second-order series."""
    return x + length * cos(mid), y + length * sin(mid)


def unicycle_step(pose: ArrayLike, v: Real, omega: Real, dt: Real) -> FloatArray:
    """Exact pose after ``dt`` [s] at constant (v, omega): an arc, or a segment when omega = 0.

    pose is (x [m], y [m], theta [rad]), or (..., 3) for a batch with v, omega and dt
    broadcasting over the leading dimensions; the returned theta is wrapped to (-pi, pi].
    Where |omega dt| < 1e-9 the segment at the mid heading is used: the series of the arc,
    exact to machine precision at that size.
    """
    x, y, theta = components(pose)
    dtheta = omega * dt
    end = theta + dtheta
    series: Any = abs(cast(Any, dtheta)) < 1e-9
    if not is_batch(series):
        return np.array(unicycle_step_one(x, y, theta, v, omega, dt))
    new_x, new_y = _arc(x, y, theta, end, v / np.where(series, 1.0, omega))
    if series.any():
        seg_x, seg_y = _segment(x, y, theta + 0.5 * dtheta, v * dt)
        new_x, new_y = np.where(series, seg_x, new_x), np.where(series, seg_y, new_y)
    return stack_last(new_x, new_y, wrap_angle(end))


def unicycle_step_one(x: Real, y: Real, theta: Real, v: Real, omega: Real, dt: Real
                      ) -> tuple[RealResult, RealResult, RealResult]:
    """:func:`unicycle_step` of one robot on floats: (x, y, theta) after ``dt``, the same bits."""
    dtheta = omega * dt
    end = theta + dtheta
    if abs(cast(Any, dtheta)) < 1e-9:
        x, y = _segment(x, y, theta + 0.5 * dtheta, v * dt)
    else:
        x, y = _arc(x, y, theta, end, v / omega)
    return x, y, wrap_angle(end)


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
    pose, v, omega = integrate_pose(
        np.array(state.pose, dtype=float), state.v, state.omega, wheel_speeds, slip.ratios,
        geometry, state.time_s, until_s, max_substep_s,
    )
    time_s = until_s if until_s - state.time_s > 0.0 else state.time_s
    return PlantState(pose=pose, time_s=time_s, v=float(v), omega=float(omega))


def integrate_pose(
    pose: FloatArray,
    v: Real,
    omega: Real,
    wheel_speeds: ArrayLike,
    slip_ratios: Callable[[float, Any, Any], ArrayLike],
    geometry: WheelGeometry,
    from_s: float,
    until_s: float,
    max_substep_s: float,
) -> tuple[FloatArray, RealResult, RealResult]:
    """The plant's integrator on arrays: poses (..., 3), wheel speeds and slip ratios (..., 2).

    Returns the pose at ``until_s`` and the (v, omega) of the last substep; with nothing to
    integrate, the inputs. ``slip_ratios(t, x, y)`` gives the true slip at a substep's start.
    """
    remaining = until_s - from_s
    if remaining <= 0.0:
        return pose, v, omega
    steps = max(1, int(np.ceil(remaining / max_substep_s - 1e-12)))
    dt = remaining / steps
    t = from_s
    # one robot: the same operations on floats (wheels_to_body, unicycle_step)
    if pose.ndim == 1:
        x, y, theta = pose.tolist()
        u_1, u_2 = np.asarray(wheel_speeds, dtype=float).tolist()
        for _ in range(steps):
            mu_1, mu_2 = cast(tuple[float, float], slip_ratios(t, x, y))
            v, omega = _body_twist(u_1 / mu_1, u_2 / mu_2, geometry)
            x, y, theta = unicycle_step_one(x, y, theta, v, omega, dt)
            t += dt
        return np.array([x, y, theta]), real(v), real(omega)
    for _ in range(steps):
        mu = slip_ratios(t, pose[..., 0], pose[..., 1])
        v, omega = wheels_to_body(wheel_speeds, geometry, mu)
        pose = unicycle_step(pose, v, omega, dt)
        t += dt
    return pose, v, omega


def _held_pieces(commands: Sequence[tuple[float, ArrayLike]], from_s: float, until_s: float
                 ) -> list[tuple[float, FloatArray]]:
    """[from_s, until_s] cut where the command changes: (duration, wheel speeds held), in order.
    ``commands`` are (time [s], wheel speeds) in time order, each held until the next; before
    the first the wheels stand."""
    pieces = []
    held = np.zeros(2)
    t = from_s
    for start, wheels in commands:
        if start <= t:
            held = np.asarray(wheels, dtype=float)
            continue
        if start >= until_s:
            break
        pieces.append((start - t, held))
        t, held = start, np.asarray(wheels, dtype=float)
    if until_s > t:
        pieces.append((until_s - t, held))
    return pieces


def predict_pose(pose: ArrayLike, measured_s: float, now_s: float,
                 commands: Sequence[tuple[float, ArrayLike]], slip_estimate: ArrayLike,
                 geometry: WheelGeometry) -> tuple[FloatArray, float, float]:
    """A pose measured at ``measured_s`` carried forward to ``now_s`` with the wheel speeds
    commanded since and the slip estimate: (pose at now, v, omega of the last piece).

    ``commands`` are (time [s], wheel speeds (left, right) [rad/s]) in time order, each held until
    the next; the wheels roll the ground at r u_k / mu_hat_k. Before the first command the robot
    is taken to stand. With ``now_s <= measured_s`` the pose is returned as it is.
    """
    x, y, theta = (float(c) for c in np.asarray(pose, dtype=float))
    mu = np.asarray(slip_estimate, dtype=float)
    v = omega = 0.0
    for duration, held in _held_pieces(commands, measured_s, now_s):
        v, omega = _body_twist(*(held / mu), geometry)
        x, y, theta = unicycle_step_one(x, y, theta, v, omega, duration)
    return np.array([x, y, theta]), float(v), float(omega)


def held_wheels(commands: Sequence[tuple[float, ArrayLike]], from_s: float, until_s: float
                ) -> FloatArray:
    """The time average over [from_s, until_s] of the wheel speeds held (``commands`` as in
    :func:`predict_pose`): what the wheels were asked over a measured interval."""
    span = until_s - from_s
    if span <= 0.0:
        return np.zeros(2)
    total = sum((held * duration for duration, held in _held_pieces(commands, from_s, until_s)),
                np.zeros(2))
    return total / span


class CommandHistory:
    """The wheel speeds a controller commanded, with the times they apply from: what a late pose
    is carried forward with (:func:`predict_pose`) and what a measured interval was asked
    (:func:`held_wheels`). Keeps ``keep_s`` of history."""

    def __init__(self, keep_s: float = 2.0) -> None:
        self.keep_s = keep_s
        self.commands: list[tuple[float, FloatArray]] = []

    def add(self, t_s: float, wheels: ArrayLike) -> None:
        """The command sent at ``t_s`` (a repeated stamp replaces the last)."""
        if self.commands and self.commands[-1][0] >= t_s:
            self.commands = [c for c in self.commands if c[0] < t_s]
        self.commands.append((t_s, np.asarray(wheels, dtype=float)))
        while len(self.commands) > 2 and self.commands[1][0] < t_s - self.keep_s:
            self.commands.pop(0)

    def predict(self, pose: ArrayLike, measured_s: float, now_s: float, slip_estimate: ArrayLike,
                geometry: WheelGeometry) -> tuple[FloatArray, float, float]:
        return predict_pose(pose, measured_s, now_s, self.commands, slip_estimate, geometry)

    def held(self, from_s: float, until_s: float) -> FloatArray:
        return held_wheels(self.commands, from_s, until_s)
