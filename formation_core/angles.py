"""Angle helpers shared by every law, and the few array helpers that let a law take either one
robot (scalars, as the nodes call it) or a batch (arrays with leading dimensions, as
:mod:`formation_core.batch` calls it) through one implementation.

The array paths use numpy's functions and operators only, never a float64 buffer filled in place
or ``np.asarray(..., dtype=float)`` on an array: an array of other numbers (dtype object, or a
subclass of ``np.ndarray`` that implements ``__array_ufunc__`` / ``__array_function__``) goes
through them as numpy dispatches it, and keeps its type."""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Real = float | FloatArray  # an argument of a law: a float for one robot, an array over a batch
# A result of a law: a float for one robot, an array over a batch. Typed Any so that one robot's
# callers (the nodes) keep using it as the float it is for them.
RealResult = Any

_FLOAT64 = np.dtype(np.float64)
_PI = float(np.pi)
_TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap ``angle`` [rad] to the interval (-pi, pi].

    Works element-wise on arrays and returns a float for a scalar input. The result is
    ``pi - mod(pi - angle, 2 pi)`` for every element; on arrays the ``mod`` (slow in numpy) is
    evaluated only where ``pi - angle`` is outside [0, 2 pi), where it would return its argument
    unchanged, so both paths give the same bits.
    """
    if type(angle) is float:  # one robot: the same bits as the array path, without numpy
        reduced_one = _PI - angle
        if not 0.0 <= reduced_one < _TWO_PI:
            reduced_one = float(np.mod(reduced_one, _TWO_PI))
        return _PI - reduced_one
    a = reals(angle)
    if a.ndim == 0:
        return float(np.pi - np.mod(np.pi - a, _TWO_PI))
    reduced = np.subtract(np.pi, a)
    outside = ~((reduced >= 0.0) & (reduced < _TWO_PI))
    if outside.any():
        np.mod(reduced, _TWO_PI, out=reduced, where=outside)
    return np.subtract(np.pi, reduced, out=reduced)


def yaw_from_quaternion(qz: float, qw: float, qx: float = 0.0, qy: float = 0.0) -> float:
    """Yaw [rad] of a unit quaternion (REP-103, z up)."""
    return float(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation by ``yaw`` [rad] about z."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, float(np.sin(half)), float(np.cos(half))


def real(value: ArrayLike) -> RealResult:
    """``value`` as a float when it is a scalar (one robot), as an array otherwise (a batch)."""
    if isinstance(value, float):
        return float(value)
    a = reals(value)
    return float(a) if a.ndim == 0 else a


def reals(value: ArrayLike) -> Any:
    """``value`` as an array of real numbers: ``np.asarray(value, dtype=float)`` for numbers,
    sequences of them and numeric arrays; an array whose numbers are Python objects (dtype
    object: exact fractions, symbols) keeps its elements and its type (numpy promotes object
    with float64 to object)."""
    a = np.asanyarray(value)
    return a if a.dtype == _FLOAT64 else a.astype(np.promote_types(a.dtype, _FLOAT64), copy=False)


def components(values: ArrayLike) -> tuple[RealResult, ...]:
    """The entries of the last axis of ``values``: k floats for a vector (one robot), k arrays
    of shape (...) for shape (..., k) (a batch)."""
    a = reals(values)
    if a.ndim == 1:
        return tuple(a.tolist())
    return tuple(a[..., c] for c in range(a.shape[-1]))


def is_batch(value: object) -> bool:
    """Whether ``value`` is a batch (an array of at least one dimension) rather than a scalar."""
    return isinstance(value, np.ndarray) and value.ndim > 0


def select(condition: object, if_true: ArrayLike, if_false: ArrayLike) -> RealResult:
    """``if_true`` where ``condition`` holds, else ``if_false``: an ``if`` for one robot,
    ``np.where`` over a batch (both values are then computed everywhere)."""
    if is_batch(condition):
        return np.where(condition, if_true, if_false)  # type: ignore[call-overload]
    return real(if_true if condition else if_false)


def stack_last(*parts: ArrayLike) -> FloatArray:
    """Scalars into a vector, or arrays (broadcast to one shape) along a new last axis:
    (...) x k -> (..., k).

    A batch's result is stored component by component (each ``result[..., c]`` is contiguous,
    laid out in memory like the first array part), which is what the laws read: they take their
    inputs apart by component. Its dtype is float64, or the parts' own (object) if it is not a
    float one; its type is that of the array part of highest ``__array_priority__``, as numpy
    chooses it for a ufunc's result.
    """
    first = parts[0]
    if (type(first) is np.ndarray and first.dtype == _FLOAT64 and first.ndim
            and first.flags.c_contiguous
            and all(type(p) is np.ndarray and p.dtype == _FLOAT64 and p.shape == first.shape
                    for p in parts)):
        # the common case, taken quickly: float arrays of one shape, the first in C order
        buffer = np.empty((len(parts), *first.shape))
        for c, p in enumerate(parts):
            buffer[c] = p
        return buffer.transpose(*range(1, first.ndim + 1), 0)
    arrays = [p for p in parts if isinstance(p, np.ndarray) and p.ndim > 0]
    if not arrays:
        return np.array(parts, dtype=float)
    shapes = {np.shape(p) for p in parts}
    shape = shapes.pop() if len(shapes) == 1 else np.broadcast_shapes(*shapes)
    template = arrays[0] if arrays[0].shape == shape else np.empty(shape)
    axes = sorted(range(len(shape)), key=lambda a: -template.strides[a])  # outermost in memory first
    dtype, prototype = _FLOAT64, arrays[0]
    for a in arrays:
        dtype = np.promote_types(dtype, a.dtype)
        if a.__array_priority__ > prototype.__array_priority__:
            prototype = a
    buffer = np.empty_like(prototype, dtype=dtype, order="C",
                           shape=(len(parts), *(shape[a] for a in axes)))
    out = buffer.transpose(0, *(1 + axes.index(d) for d in range(len(shape))))
    for c, p in enumerate(parts):
        out[c] = p
    return out.transpose(*range(1, len(shape) + 1), 0)  # the parts' axis last


def weighted_sum(weights: ArrayLike, values: ArrayLike, source_axis: int) -> FloatArray:
    """sum_s w_s x_s over the source axis of ``values`` (``-1`` for scalars per source, ``-2`` for
    vectors per source); ``weights`` has the source axis last.

    One robot's sum (1-D weights, no batch dimensions) is the matrix product, as it always was
    (BLAS, fused multiply-adds); a batch's is accumulated source by source, so a batch's sums
    may differ from one robot's in the last bit.
    """
    w = np.asarray(weights, dtype=float)
    x = np.asarray(values, dtype=float)
    if w.ndim == 1 and x.ndim == (1 if source_axis == -1 else 2):
        return np.asarray(w @ x)
    xs = np.moveaxis(x, source_axis, 0)
    ws = np.moveaxis(w, -1, 0)
    if source_axis == -2:
        ws = ws[..., None]
    total = ws[0] * xs[0]
    for k in range(1, xs.shape[0]):
        total = total + ws[k] * xs[k]
    return total


def dot_last(a: ArrayLike, b: ArrayLike) -> RealResult:
    """a . b over the last axis: the BLAS dot product for two vectors, as for one robot before."""
    x, y = reals(a), reals(b)
    if x.ndim == 1 and y.ndim == 1:
        return float(x @ y)
    return np.sum(x * y, axis=-1)


# -- elementary functions of one robot's floats or a batch's arrays ------------------------------
# A law written with these runs on Python floats for one robot (no numpy call per operation, the
# nodes' case: numpy's per-call cost on a scalar or a 3-vector is most of a law's time there) and
# on arrays for a batch, through one implementation. Transcendental functions are numpy's for
# both, so that one robot's results are the bits of the same element in a batch.


def exp(x: Real) -> RealResult:
    """e**x: a float for a float, an array for an array (numpy's exp either way)."""
    return float(np.exp(x)) if type(x) is float else np.exp(x)


def log(x: Real) -> RealResult:
    """Natural logarithm (numpy's), float for float."""
    return float(np.log(x)) if type(x) is float else np.log(x)


def sin(x: Real) -> RealResult:
    """Sine (numpy's), float for float."""
    return float(np.sin(x)) if type(x) is float else np.sin(x)


def cos(x: Real) -> RealResult:
    """Cosine (numpy's), float for float."""
    return float(np.cos(x)) if type(x) is float else np.cos(x)


def clip_unit(x: Real) -> RealResult:
    """``x`` clipped to [-1, 1] (NaN stays NaN), float for float."""
    if type(x) is float:
        return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
    return np.clip(x, -1.0, 1.0)


def sign(x: Real) -> RealResult:
    """-1, 0 or 1 (NaN for NaN), float for float."""
    if type(x) is float:
        return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (0.0 if x == 0.0 else x))
    return np.sign(x)


def sqrt(x: Real) -> RealResult:
    """Square root (correctly rounded in both math and numpy), float for float."""
    return math.sqrt(x) if type(x) is float and x >= 0.0 else np.sqrt(x)


def arctan(x: Real) -> RealResult:
    """Arc tangent (numpy's), float for float."""
    return float(np.arctan(x)) if type(x) is float else np.arctan(x)


def arctan2(y: Real, x: Real) -> RealResult:
    """Two-argument arc tangent (numpy's), float for two floats."""
    return float(np.arctan2(y, x)) if type(y) is float and type(x) is float else np.arctan2(y, x)


def tanh(x: Real) -> RealResult:
    """Hyperbolic tangent (numpy's), float for float."""
    return float(np.tanh(x)) if type(x) is float else np.tanh(x)


def sinc(x: Real) -> RealResult:
    """Normalized sinc sin(pi x) / (pi x) (numpy's), float for float."""
    if type(x) is float:  # numpy's sinc on a float, without its array machinery: same bits
        y = _PI * (x if x != 0.0 else 1.0e-20)
        return float(np.sin(y)) / y
    return np.sinc(x)
