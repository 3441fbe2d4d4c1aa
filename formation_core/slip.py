"""Slip that varies in time and space (issue 7): the :class:`SlipField` the sim integrates over.

A robot has its own per-wheel slip (``slip`` in the topology), which may ramp linearly to other
values over a time window; wherever it drives inside a slip patch (a rectangle of the world:
ice, sand, a wet floor) the patch's ratios replace its own. Patches are checked in file order and
the first that contains the robot wins. Pure functions of (t, x, y): the sim samples them at the
start of each integration substep.

Parameters cross the ROS boundary as double arrays (``slip_ramp``: four values;
``slip_patches``: six per patch, in a row, of ``sim_robot``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from formation_core.kinematics import ConstantSlip


@dataclass(frozen=True)
class VaryingSlip:
    """Base (left, right) slip, an optional linear ramp, and patches; see the module doc."""

    left: float
    right: float
    ramp: tuple[float, float, float, float] | None = None  # (left, right, start_s, duration_s)
    patches: tuple[tuple[float, float, float, float, float, float], ...] = ()  # x0 x1 y0 y1 l r

    def __post_init__(self) -> None:
        values = [self.left, self.right]
        values += [] if self.ramp is None else [self.ramp[0], self.ramp[1]]
        values += [p[4] for p in self.patches] + [p[5] for p in self.patches]
        if not all(v > 0 for v in values):
            raise ValueError(f"slip ratios must be > 0, got {values}")

    def base(self, t: float) -> tuple[float, float]:
        if self.ramp is None:
            return self.left, self.right
        to_left, to_right, start, duration = self.ramp
        if t <= start:
            return self.left, self.right
        f = 1.0 if duration <= 0.0 or t >= start + duration else (t - start) / duration
        return (self.left + f * (to_left - self.left), self.right + f * (to_right - self.right))

    def ratios(self, t: float, x: float, y: float) -> tuple[float, float]:
        for x0, x1, y0, y1, left, right in self.patches:
            if x0 <= x <= x1 and y0 <= y <= y1:
                return left, right
        return self.base(t)


def slip_field(left: float, right: float, ramp: Sequence[float] = (),
               patches: Sequence[float] = ()) -> Any:
    """The slip field of a sim: :class:`ConstantSlip` when nothing varies (the sim then takes
    one exact arc per interval), else :class:`VaryingSlip`. ``ramp``: empty or (left, right,
    start_s, duration_s); ``patches``: (x0, x1, y0, y1, left, right) per patch, in a row."""
    if len(ramp) not in (0, 4):
        raise ValueError(f"slip_ramp must be [left, right, start_s, duration_s], got {list(ramp)}")
    if len(patches) % 6:
        raise ValueError(f"slip_patches must be 6 values per patch (x0, x1, y0, y1, left, right), "
                         f"got {len(patches)}")
    if not ramp and not patches:
        return ConstantSlip(left, right)
    rows = tuple(tuple(float(v) for v in patches[k:k + 6]) for k in range(0, len(patches), 6))
    return VaryingSlip(left, right, tuple(float(v) for v in ramp) if ramp else None,  # type: ignore[arg-type]
                       rows)  # type: ignore[arg-type]
