"""What a robot of a known kind can report of itself: the physics check of an odometry.

A diff-drive robot with wheel radius r, half-track R and wheels no faster than u_max moves at
|v| <= r u_max and turns at |omega| <= r u_max / R, and between two of its odometries its pose
moves by what its velocities over the interval allow. An odometry that says otherwise (an
intruder's, a driver's glitch, a relocalization jump) is refused by the node that hears it
(counted, said, and the robot not steered by it; issue 26, docs/observer.md). The fixed
``convert.MAX_INPUT`` bound stays only where no physics applies (a position in the world).

Pure: no rclpy, no I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class MotionLimits:
    """What a robot of one kind can do, with ``margin`` (slip below 1 lets a wheel's ground speed
    exceed r u; a driver's twist lags its pose) and tolerances on a pose's step (the pose
    source's noise, its quantisation). inf: unknown (then only the pose's step is checked).

    restart_s: a robot whose odometry was refused this long is taken afresh from its next one
    (a relocalization: a real pose source that jumped once must not hold the robot forever)."""

    max_speed_m_s: float = math.inf
    max_turn_rate_rad_s: float = math.inf
    margin: float = 2.0
    tolerance_m: float = 0.1
    tolerance_rad: float = 0.2
    restart_s: float = 0.5


class OdometrySample(NamedTuple):
    """One odometry as the check needs it: stamp [s], pose (x, y, theta), v [m/s], omega [rad/s]."""

    stamp_s: float
    pose: tuple[float, float, float]
    v: float
    omega: float


def wrapped(angle: float) -> float:
    """``angle`` in (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def odometry_problem(odom: OdometrySample, previous: OdometrySample | None, limits: MotionLimits) -> str | None:
    """Why ``odom`` is not an odometry a robot of this kind could give after ``previous`` (its
    last one taken; None: none, or refused for longer than ``limits.restart_s``), or None when
    it could.

    Refused: a speed or turn rate beyond the robot's (times the margin); a pose that moved
    farther than the larger of the two ends' speeds (times the margin) allows over the interval,
    plus the tolerance; a heading that turned likewise beyond the turn rates. An odometry older
    than ``previous`` (delivered late) is judged over the interval back to it.
    """
    if abs(odom.v) > limits.margin * limits.max_speed_m_s:
        return f"speed {odom.v:.3g} m/s beyond the robot's {limits.max_speed_m_s:.3g} m/s"
    if abs(odom.omega) > limits.margin * limits.max_turn_rate_rad_s:
        return (f"turn rate {odom.omega:.3g} rad/s beyond the robot's "
                f"{limits.max_turn_rate_rad_s:.3g} rad/s")
    if previous is None:
        return None
    h = abs(odom.stamp_s - previous.stamp_s)
    if h > limits.restart_s:
        return None
    moved = math.hypot(odom.pose[0] - previous.pose[0], odom.pose[1] - previous.pose[1])
    reach = limits.margin * h * max(abs(odom.v), abs(previous.v)) + limits.tolerance_m
    if moved > reach:
        return f"pose moved {moved:.3g} m in {h:.3g} s where its speeds allow {reach:.3g} m"
    turned = abs(wrapped(odom.pose[2] - previous.pose[2]))
    swing = limits.margin * h * max(abs(odom.omega), abs(previous.omega)) + limits.tolerance_rad
    if turned > swing:
        return f"heading turned {turned:.3g} rad in {h:.3g} s where its turn rates allow {swing:.3g}"
    return None


class OdometryCheck:
    """The check as a node keeps it: the last odometry taken, and what was refused.

    :meth:`problem` says why an odometry is refused (None: taken, and it becomes the reference
    of the next). A refused one leaves the reference as it was, so that a flood of false poses
    between true ones is refused whole; ``limits.restart_s`` after the last one taken, the next
    is taken afresh."""

    def __init__(self, limits: MotionLimits) -> None:
        self.limits = limits
        self.last: OdometrySample | None = None
        self.refused = 0

    def problem(self, odom: OdometrySample) -> str | None:
        problem = odometry_problem(odom, self.last, self.limits)
        if problem is not None:
            self.refused += 1
            return problem
        if self.last is None or odom.stamp_s > self.last.stamp_s:
            self.last = odom
        return None
