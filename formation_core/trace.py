"""Traced scalars: run a law once on symbols, get its expression graph, emit it as C.

A :class:`Sym` stands for one lane of a batch (one run's value of one quantity). The laws of
:mod:`formation_core` take it where they take a batch's arrays: Python's operators and numpy's
ufuncs (``np.sin``, ``np.where``, ``np.clip``, ...) on it build a node of a :class:`Trace`
instead of computing, and the helpers of :mod:`formation_core.angles` pass it (and object arrays
of it, a traced vector) through. What comes out is the graph of the very operations the numpy
batch performs, in the same order, which :func:`Trace.emit_c` writes as the body of a C loop
over lanes (:mod:`formation_core.batch_kernel` compiles and runs it).

Values that are the same in every lane (what a tick shares: the reference, the period) may carry
a concrete sample value. A law may branch on such a value (``if h <= 0.0``); the trace records
the branch taken as a :class:`Guard` and :meth:`Trace.evaluate` lets the caller check, on every
tick's actual values, that each guard holds, before trusting the trace. Branching on a value
that differs between lanes raises :class:`TraceError`: a law must use ``select``/``np.where``
there, as it must for a numpy batch.

Semantics follow numpy's float64 loops: ``np.maximum``/``np.minimum``/``np.clip`` propagate NaN,
``np.sign`` keeps NaN, ``np.mod`` takes the sign of the divisor, ``np.sinc`` is sin(pi x)/(pi x)
with x = 0 replaced by 1e-20. Elementary functions are the C library's vector variants in the
compiled kernel, so their results may differ from numpy's in the last bits.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

FLOAT, BOOL = "f", "b"


class TraceError(TypeError):
    """A law did something with a traced value that a compiled kernel cannot do; one line."""


@dataclass(frozen=True)
class Guard:
    """A branch a law took on a lane-uniform value: node ``node`` evaluated to ``value``."""

    node: int
    value: float


def _c_float(x: float) -> str:
    if math.isnan(x):
        return "__builtin_nan(\"\")"
    if math.isinf(x):
        return "__builtin_inf()" if x > 0 else "(-__builtin_inf())"
    return f"({float(x).hex()})"


def _np_where(c: Any, a: Any, b: Any) -> Any:
    return np.where(c, a, b)


def _np_sinc_y(x: Any) -> Any:  # the argument numpy's sinc takes the sine of
    return np.pi * np.where(x == 0, 1.0e-20, x)


def _np_mod(a: Any, b: Any) -> Any:
    return np.mod(a, b)


# op: (result kind, arity, numpy evaluation, C expression template over argument names)
_OPS: dict[str, tuple[str, int, Callable[..., Any], str]] = {
    "add": (FLOAT, 2, np.add, "{0} + {1}"),
    "sub": (FLOAT, 2, np.subtract, "{0} - {1}"),
    "mul": (FLOAT, 2, np.multiply, "{0} * {1}"),
    "div": (FLOAT, 2, np.true_divide, "{0} / {1}"),
    "neg": (FLOAT, 1, np.negative, "-{0}"),
    "abs": (FLOAT, 1, np.absolute, "__builtin_fabs({0})"),
    "sqrt": (FLOAT, 1, np.sqrt, "__builtin_sqrt({0})"),
    "floor": (FLOAT, 1, np.floor, "__builtin_floor({0})"),
    "ceil": (FLOAT, 1, np.ceil, "__builtin_ceil({0})"),
    "sin": (FLOAT, 1, np.sin, "sin({0})"),
    "cos": (FLOAT, 1, np.cos, "cos({0})"),
    "exp": (FLOAT, 1, np.exp, "exp({0})"),
    "log": (FLOAT, 1, np.log, "log({0})"),
    "atan": (FLOAT, 1, np.arctan, "atan({0})"),
    "tanh": (FLOAT, 1, np.tanh, "tanh({0})"),
    "atan2": (FLOAT, 2, np.arctan2, "atan2({0}, {1})"),
    "hypot": (FLOAT, 2, np.hypot, "hypot({0}, {1})"),
    # numpy 2's float64 maximum/minimum: NaN from either side, the second operand on a tie
    # (np.maximum(0.0, -0.0) is -0.0)
    "max": (FLOAT, 2, np.maximum, "((({0} > {1}) | __builtin_isnan({0})) ? {0} : {1})"),
    "min": (FLOAT, 2, np.minimum, "((({0} < {1}) | __builtin_isnan({0})) ? {0} : {1})"),
    # np.clip(x, lo, hi) with scalar bounds: NaN from any operand; x on a tie with a bound
    "clip": (FLOAT, 3, np.clip,
             "((((({0} < {1}) | __builtin_isnan({1})) ? {1} : {0}) > {2}) | __builtin_isnan({2}) "
             "? {2} : ((({0} < {1}) | __builtin_isnan({1})) ? {1} : {0}))"),
    "sign": (FLOAT, 1, np.sign,
             "({0} > 0.0 ? 1.0 : ({0} < 0.0 ? -1.0 : ({0} == 0.0 ? 0.0 : {0})))"),
    # numpy's float mod, as a - b floor(a / b) with the sign of b: numpy's bits (an fmod, then
    # a fix-up) where |a / b| < 2, which is where the laws use it (wrap_angle of angles within a
    # few pi); beyond, it differs in the last bits and loses up to |a| 2^-52 (there is no vector
    # fmod in libmvec)
    "mod": (FLOAT, 2, _np_mod, "({0} - {1} * __builtin_floor({0} / {1}))"),
    "lt": (BOOL, 2, np.less, "{0} < {1}"),
    "le": (BOOL, 2, np.less_equal, "{0} <= {1}"),
    "gt": (BOOL, 2, np.greater, "{0} > {1}"),
    "ge": (BOOL, 2, np.greater_equal, "{0} >= {1}"),
    "eq": (BOOL, 2, np.equal, "{0} == {1}"),
    "ne": (BOOL, 2, np.not_equal, "{0} != {1}"),
    "isnan": (BOOL, 1, np.isnan, "__builtin_isnan({0})"),
    "and": (BOOL, 2, np.logical_and, "{0} & {1}"),
    "or": (BOOL, 2, np.logical_or, "{0} | {1}"),
    "not": (BOOL, 1, np.logical_not, "!{0}"),
    "where": (FLOAT, 3, _np_where, "{0} ? {1} : {2}"),
}

# the C library functions a kernel calls (declared SIMD so that loops over lanes vectorize)
C_FUNCTIONS = {"sin": 1, "cos": 1, "exp": 1, "log": 1, "atan": 1, "tanh": 1, "atan2": 2,
               "hypot": 2}

_UFUNCS: dict[Any, str] = {
    np.add: "add", np.subtract: "sub", np.multiply: "mul", np.true_divide: "div",
    np.negative: "neg", np.absolute: "abs", np.fabs: "abs", np.sqrt: "sqrt", np.floor: "floor",
    np.ceil: "ceil", np.sin: "sin", np.cos: "cos", np.exp: "exp", np.log: "log",
    np.arctan: "atan", np.tanh: "tanh", np.arctan2: "atan2", np.hypot: "hypot",
    np.maximum: "max", np.minimum: "min", np.sign: "sign", np.remainder: "mod", np.less: "lt",
    np.less_equal: "le", np.greater: "gt", np.greater_equal: "ge", np.equal: "eq",
    np.not_equal: "ne", np.isnan: "isnan", np.logical_and: "and", np.logical_or: "or",
    np.logical_not: "not", np.bitwise_and: "and", np.bitwise_or: "or", np.invert: "not",
}


class Trace:
    """The expression graph of one traced computation: nodes in creation order (a topological
    order), shared when equal (the same operation of the same operands is one node)."""

    def __init__(self) -> None:
        self.ops: list[str] = []
        self.args: list[tuple[Any, ...]] = []
        self.kinds: list[str] = []
        self.values: list[Any] = []  # a concrete value where every operand has one, else None
        self._index: dict[tuple[Any, ...], int] = {}
        self.inputs: dict[str, list[tuple[int, int]]] = {}  # space -> [(slot, node)]
        self.guards: list[Guard] = []

    # -- building -------------------------------------------------------------------------
    def _node(self, op: str, args: tuple[Any, ...], kind: str, value: Any = None) -> Sym:
        key = (op, *args)
        found = self._index.get(key)
        if found is not None:
            return Sym(self, found)
        self.ops.append(op)
        self.args.append(args)
        self.kinds.append(kind)
        self.values.append(value)
        index = len(self.ops) - 1
        self._index[key] = index
        return Sym(self, index)

    def input(self, space: str, slot: int, sample: float | None = None) -> Sym:
        """Slot ``slot`` of input space ``space`` (what the kernel loads); ``sample``, for a
        lane-uniform input, is the value branches are taken on."""
        value = None if sample is None else np.float64(sample)
        node = self._node("in", (space, slot), FLOAT, value)
        self.inputs.setdefault(space, []).append((slot, node.index))
        return node

    def const(self, x: Any) -> Sym:
        if isinstance(x, (bool, np.bool_)):
            return self._node("bconst", (bool(x),), BOOL, np.bool_(x))
        value = np.float64(x)
        return self._node("const", (float(value).hex(),), FLOAT, value)

    def lift(self, x: Any) -> Sym | None:
        if isinstance(x, Sym):
            if x.trace is not self:
                raise TraceError("values of two traces met in one operation")
            return x
        if isinstance(x, (bool, np.bool_, int, float, np.integer, np.floating)):
            return self.const(x)
        if isinstance(x, np.ndarray) and x.ndim == 0 and x.dtype != object:
            return self.const(x.item())
        return None

    def apply(self, op: str, *operands: Any) -> Any:
        kind, arity, numpy_fn, _ = _OPS[op]
        if len(operands) != arity:
            raise TraceError(f"{op} takes {arity} operands, got {len(operands)}")
        lifted = [self.lift(x) for x in operands]
        if any(s is None for s in lifted):
            return NotImplemented
        ids = tuple(s.index for s in lifted)  # type: ignore[union-attr]
        kinds = [self.kinds[i] for i in ids]
        if op in ("and", "or", "not"):
            if FLOAT in kinds:
                raise TraceError(f"{op} of a number and a truth value is not traced")
        elif op not in ("where", "eq", "ne") and BOOL in kinds:
            raise TraceError(f"{op} of a truth value is not traced (numpy and C disagree on it)")
        if op == "where":
            if self.kinds[ids[0]] != BOOL:
                ids = (self.apply("ne", lifted[0], 0.0).index, *ids[1:])
            if self.kinds[ids[1]] == BOOL or self.kinds[ids[2]] == BOOL:
                raise TraceError("np.where between booleans is not traced")
        values = [self.values[i] for i in ids]
        value = None
        if all(v is not None for v in values):
            with np.errstate(all="ignore"):
                value = numpy_fn(*values)
        return self._node(op, ids, kind, value)

    # -- reading --------------------------------------------------------------------------
    def live(self, outputs: Iterable[int]) -> list[int]:
        """The nodes the outputs depend on, in creation order."""
        seen: set[int] = set()
        stack = list(outputs)
        while stack:
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            if self.ops[i] not in ("in", "const", "bconst"):
                stack.extend(self.args[i])
        return sorted(seen)

    def evaluate(self, nodes: Sequence[int], inputs: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """Nodes evaluated with numpy (the semantics of the graph, for checks): ``inputs`` maps
        a space to an array (slots, ...) of its values, broadcasting over the trailing axes."""
        values: dict[int, Any] = {}
        with np.errstate(all="ignore"):
            for i in self.live(nodes):
                op, args = self.ops[i], self.args[i]
                if op == "in":
                    values[i] = inputs[args[0]][args[1]]
                elif op == "const":
                    values[i] = np.float64(float.fromhex(args[0]))
                elif op == "bconst":
                    values[i] = np.bool_(args[0])
                else:
                    values[i] = _OPS[op][2](*(values[a] for a in args))
        return [values[i] for i in nodes]

    def guards_hold(self, inputs: Mapping[str, np.ndarray]) -> bool:
        """Whether every recorded branch goes the same way for the given lane-uniform inputs."""
        if not self.guards:
            return True
        got = self.evaluate([g.node for g in self.guards], inputs)
        return all(bool(np.all(v == g.value)) for v, g in zip(got, self.guards, strict=True))

    def emit_c(self, outputs: Sequence[tuple[str, int, int]], lane: str, uniform: set[str]) -> str:
        """C statements computing ``outputs`` ((space, slot, node): store node into slot of
        space) for one lane: an input of a ``uniform`` space reads ``<space>[slot]``, any other
        ``<space>[slot * stride + lane]``; every output is stored after every input is read."""
        lines: list[str] = []
        stores: list[str] = []
        names: dict[int, str] = {}
        for i in self.live(n for _, _, n in outputs):
            op, args = self.ops[i], self.args[i]
            if op == "const":
                names[i] = _c_float(float.fromhex(args[0]))
                continue
            if op == "bconst":
                names[i] = "1" if args[0] else "0"
                continue
            name = f"t{i}"
            names[i] = name
            ctype = "int" if self.kinds[i] == BOOL else "double"
            if op == "in":
                space, slot = args
                source = f"{space}[{slot}]" if space in uniform else f"{space}[{slot} * stride + {lane}]"
                lines.append(f"const double {name} = {source};")
            else:
                expr = _OPS[op][3].format(*(names[a] for a in args))
                lines.append(f"const {ctype} {name} = {expr};")
        for space, slot, node in outputs:
            stores.append(f"{space}[{slot} * stride + {lane}] = {names[node]};")
        return "\n".join(lines + stores)



class Sym:
    """One node of a :class:`Trace`, used as a number (see the module docstring)."""

    __slots__ = ("trace", "index")
    __array_priority__ = 1000.0

    def __init__(self, trace: Trace, index: int) -> None:
        self.trace = trace
        self.index = index

    @property
    def value(self) -> Any:
        return self.trace.values[self.index]

    def _op(self, op: str, *others: Any) -> Any:
        return self.trace.apply(op, self, *others)

    def _rop(self, op: str, other: Any) -> Any:
        return self.trace.apply(op, other, self)

    def __pos__(self) -> Sym:
        return self

    def __eq__(self, o: Any) -> Any:
        return self._op("eq", o)

    def __ne__(self, o: Any) -> Any:
        return self._op("ne", o)

    __hash__ = None  # type: ignore[assignment]

    def __pow__(self, p: Any) -> Any:
        if p == 2:
            return self._op("mul", self)  # x * x: what x**2 rounds to (both are correctly rounded)
        raise TraceError(f"x ** {p!r} is not traced")

    def _sampled(self, refusal: str) -> float:
        """The sample value of a lane-uniform node, recorded as a guard; ``refusal`` if the
        value differs between lanes."""
        if self.value is None:
            raise TraceError(refusal)
        value = float(self.value)
        self.trace.guards.append(Guard(self.index, value))
        return value

    def __bool__(self) -> bool:
        return bool(self._sampled("a law branches on a value that differs between runs; use select()"))

    def __float__(self) -> float:
        return self._sampled("a traced value that differs between runs was turned into a float")

    def __int__(self) -> int:
        return int(self.__float__())

    # a batch's ``.any()``/``.all()`` guards a cheaper path; a kernel computes both paths and
    # selects, which is what the expensive path does, so "some" and "not all" are always safe
    def any(self) -> bool:
        return True

    def all(self) -> bool:
        return False

    def _apply(self, op: str, operands: Sequence[Any]) -> Any:
        """``op`` of operands of which one is this Sym; with a traced vector among them,
        element by element, as an object array."""
        if any(isinstance(x, np.ndarray) and x.ndim > 0 for x in operands):
            trace = self.trace
            return np.frompyfunc(lambda *a: trace.apply(op, *a), len(operands), 1)(*operands)
        return self.trace.apply(op, *operands)

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        op = _UFUNCS.get(ufunc)
        if method != "__call__" or op is None or kwargs:
            raise TraceError(f"numpy {ufunc.__name__}.{method} is not traced")
        return self._apply(op, inputs)

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        if func is np.where and len(args) == 3 and not kwargs:
            return self.trace.apply("where", *args)
        if func is np.clip and len(args) == 3 and not kwargs:
            return self._apply("clip", args)
        if func is np.sinc and not kwargs:
            y = _np_sinc_y(args[0])
            return np.sin(y) / y
        if func is np.shape:
            return ()
        raise TraceError(f"numpy {func.__name__} is not traced")

    def __repr__(self) -> str:
        return f"Sym({self.trace.ops[self.index]} #{self.index})"


# Python's operators on a Sym: the operation and, for the reflected form (2.0 - x), its name
_OPERATORS = {"add": ("__add__", "__radd__"), "sub": ("__sub__", "__rsub__"),
              "mul": ("__mul__", "__rmul__"), "div": ("__truediv__", "__rtruediv__"),
              "lt": ("__lt__", None), "le": ("__le__", None), "gt": ("__gt__", None),
              "ge": ("__ge__", None), "and": ("__and__", "__rand__"), "or": ("__or__", "__ror__"),
              "neg": ("__neg__", None), "abs": ("__abs__", None), "not": ("__invert__", None)}


def _operator(op: str, reflected: bool) -> Callable[..., Any]:
    def method(self: Sym, *other: Any) -> Any:
        return self._rop(op, *other) if reflected else self._op(op, *other)
    method.__name__ = op
    return method


# what numpy's object loops call on an element (np.cos of an object array calls x.cos())
for _name, _op in (("sin", "sin"), ("cos", "cos"), ("exp", "exp"), ("log", "log"),
                   ("sqrt", "sqrt"), ("arctan", "atan"), ("tanh", "tanh"), ("arctan2", "atan2"),
                   ("hypot", "hypot"), ("floor", "floor"), ("ceil", "ceil")):
    setattr(Sym, _name, _operator(_op, False))


for _op_name, (_forward, _reflected) in _OPERATORS.items():
    setattr(Sym, _forward, _operator(_op_name, False))
    if _reflected:
        setattr(Sym, _reflected, _operator(_op_name, True))


def is_traced(value: object) -> bool:
    """Whether ``value`` is traced: a :class:`Sym`, or an object array or sequence holding one."""
    if isinstance(value, Sym):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype == object
    if isinstance(value, (tuple, list)):
        return any(is_traced(v) for v in value)
    return False


def vector(parts: Sequence[Any]) -> np.ndarray:
    """A traced vector: an object array of the parts (traced or not)."""
    out = np.empty(len(parts), dtype=object)
    for k, p in enumerate(parts):
        out[k] = p
    return out
