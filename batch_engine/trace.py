"""Traced arrays: run the laws once on symbols, get their expression graph, emit it as C.

A :class:`Traced` array is a batch of one run whose values are symbols: an ``np.ndarray``
subclass of dtype object, shape ``(1, ...)`` like a batch's ``(B, ...)``, each element a
:class:`Sym` (one node of a :class:`Trace`) or a plain number. The laws of
:mod:`formation_core` take it where they take a batch's float arrays and run their batch path on
it, unchanged: numpy dispatches every ufunc on it (operators, ``np.sin``, ``np.mod``, comparisons,
``out=`` and ``where=`` included) to :meth:`Traced.__array_ufunc__`, which records one node per
element instead of computing, and its array functions to :meth:`Traced.__array_function__`,
which traces ``np.where`` and ``np.clip`` element by element and hands every other function
(``np.stack``, ``np.moveaxis``, ``np.sum``, ``np.max``, ``np.sinc``, ``np.empty_like``, ...) to
numpy's own implementation, whose ufunc calls come back here. What comes out is the graph of the
very operations the numpy batch performs, in the same order, which :meth:`Trace.emit_c` writes
as the body of a C loop over runs (:mod:`batch_engine.kernel` compiles and runs it).

Values that are the same in every run (what a tick shares: the reference, the period) may carry
a concrete sample value. A law may branch on such a value (``if h <= 0.0``); the trace records
the branch taken as a :class:`Guard` and :meth:`Trace.guards_hold` lets the caller check, on
every tick's actual values, that each guard holds, before trusting the trace. Branching on a
value that differs between runs raises :class:`TraceError`: a law must use ``np.where`` there,
as it must for a numpy batch. A batch's ``.any()`` / ``.all()`` over runs guards a cheaper path
(``if not series.any(): skip``); the trace cannot know the runs, so it answers "some run may, not
every run does" (:class:`Undecided`), and the law computes every case and selects, which is what
its batch path does for a batch that has both kinds of run.

Semantics follow numpy's float64 loops: ``np.maximum``/``np.minimum``/``np.clip`` propagate NaN,
``np.sign`` keeps NaN, ``np.mod`` takes the sign of the divisor, reductions add (or take the max)
left to right. Elementary functions are the C library's vector variants in the compiled kernel,
so their results may differ from numpy's in the last bits.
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
    """A branch a law took on a run-uniform value: node ``node`` evaluated to ``value``."""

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
    # np.clip(x, lo, hi): NaN from any operand; x on a tie with a bound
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

# the C library functions a kernel calls (declared SIMD so that loops over runs vectorize)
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
_FOLDS = ("add", "mul", "max", "min", "and", "or")  # the reductions traced (left to right)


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
        self._loops: dict[tuple[str, int], Any] = {}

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

    def input(self, space: str, slot: int, sample: float | None = None) -> Traced:
        """Slot ``slot`` of input space ``space`` (what the kernel loads), as a batch of one
        run; ``sample``, for a run-uniform input, is the value branches are taken on."""
        value = None if sample is None else np.float64(sample)
        node = self._node("in", (space, slot), FLOAT, value)
        self.inputs.setdefault(space, []).append((slot, node.index))
        return traced(node)

    def const(self, x: Any) -> Sym:
        if isinstance(x, (bool, np.bool_)):
            return self._node("bconst", (bool(x),), BOOL, np.bool_(x))
        value = np.float64(x)
        return self._node("const", (float(value).hex(),), FLOAT, value)

    def lift(self, x: Any) -> Sym:
        """``x`` as a node: a :class:`Sym`, a number, or a traced array of one value."""
        if isinstance(x, Sym):
            if x.trace is not self:
                raise TraceError("values of two traces met in one operation")
            return x
        if isinstance(x, (bool, np.bool_, int, float, np.integer, np.floating)):
            return self.const(x)
        if isinstance(x, np.ndarray) and x.size == 1 and (x.ndim == 0 or isinstance(x, Traced)):
            return self.lift(x.reshape(-1)[0] if isinstance(x, Traced) else x.item())
        raise TraceError(f"{type(x).__name__} is not a value the trace takes")

    def apply(self, op: str, *operands: Any) -> Sym:
        """The node of ``op`` on ``operands`` (nodes or numbers)."""
        kind, arity, numpy_fn, _ = _OPS[op]
        if len(operands) != arity:
            raise TraceError(f"{op} takes {arity} operands, got {len(operands)}")
        lifted = [self.lift(x) for x in operands]
        ids = tuple(s.index for s in lifted)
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
            if self.ops[ids[0]] == "bconst":  # a known condition: the operand it selects
                return Sym(self, ids[1] if self.args[ids[0]][0] else ids[2])
            if self.ops[ids[0]] == "not":  # where(~c, a, b) is where(c, b, a)
                ids = (self.args[ids[0]][0], ids[2], ids[1])
        values = [self.values[i] for i in ids]
        value = None
        if all(v is not None for v in values):
            with np.errstate(all="ignore"):
                value = numpy_fn(*values)
        return self._node(op, ids, kind, value)

    def loop(self, op: str, arity: int) -> Any:
        """``op`` as numpy's loop over object arrays of nodes and numbers (a ufunc)."""
        found = self._loops.get((op, arity))
        if found is None:
            found = np.frompyfunc(lambda *a: self.apply(op, *a), arity, 1)
            self._loops[(op, arity)] = found
        return found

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
        """Whether every recorded branch goes the same way for the given run-uniform inputs."""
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
    """One node of a :class:`Trace`: an element of a :class:`Traced` array. It computes
    nothing itself (the array does); it only answers a branch on a run-uniform value."""

    __slots__ = ("trace", "index")

    def __init__(self, trace: Trace, index: int) -> None:
        self.trace = trace
        self.index = index

    @property
    def value(self) -> Any:
        return self.trace.values[self.index]

    def _sampled(self, refusal: str) -> float:
        """The sample value of a run-uniform node, recorded as a guard; ``refusal`` if the
        value differs between runs."""
        if self.value is None:
            raise TraceError(refusal)
        value = float(self.value)
        self.trace.guards.append(Guard(self.index, value))
        return value

    def __bool__(self) -> bool:
        return bool(self._sampled("a law branches on a value that differs between runs; use np.where"))

    def __float__(self) -> float:
        return self._sampled("a traced value that differs between runs was turned into a float")

    def __int__(self) -> int:
        return int(self.__float__())

    def __repr__(self) -> str:
        return f"Sym({self.trace.ops[self.index]} #{self.index})"


class Undecided:
    """``any()`` / ``all()`` over the runs of a traced array: only a branch may read it, and it
    answers what makes the law compute every case ("some run may": True, "every run does":
    False)."""

    __slots__ = ("answer",)

    def __init__(self, answer: bool) -> None:
        self.answer = answer

    def __bool__(self) -> bool:
        return self.answer

    def __repr__(self) -> str:
        return f"Undecided({self.answer})"


def traced(*elements: Any) -> Traced:
    """A traced array of shape (len(elements),) (one element: a batch of one run)."""
    out = np.empty(len(elements), dtype=object)
    for k, e in enumerate(elements):
        out[k] = e
    return out.view(Traced)


def _trace_of(values: Iterable[Any]) -> Trace:
    for v in values:
        if isinstance(v, Sym):
            return v.trace
        if isinstance(v, Traced):
            for e in v.flat:
                if isinstance(e, Sym):
                    return e.trace
    raise TraceError("no traced value among the operands")


def _plain(x: Any) -> np.ndarray:
    """An operand for a trace's loops: a traced array as the object array it is (no dispatch),
    a number or numeric array as an array."""
    return np.asarray(x)


def elementwise(op: str, operands: Sequence[Any], out: Any = None, where: Any = True) -> Traced:
    """``op`` element by element (numpy broadcasting), as a traced array; with ``out`` (and
    ``where``), written into ``out`` as a ufunc writes it, and ``out`` returned."""
    trace = _trace_of([*operands, out, where])
    result = np.asarray(trace.loop(op, len(operands))(*map(_plain, operands)), dtype=object)
    if out is None:
        if where is not True:
            raise TraceError("where= without out= is not traced")
        return result.view(Traced)
    if where is not True:
        result = np.asarray(trace.loop("where", 3)(_plain(where), result, _plain(out)), dtype=object)
    out[...] = result
    return out


def _reduce(op: str, array: Any, axis: Any = 0, dtype: Any = None, out: Any = None,
            keepdims: bool = False, **rest: Any) -> Any:
    """A ufunc's reduce on a traced array: left to right along one axis within a run; over the
    runs (axis 0, or every axis), ``any``/``all`` are :class:`Undecided`, the rest refused."""
    if out not in (None, (None,)) or rest.get("where", True) is not True or "initial" in rest:
        raise TraceError(f"a reduction ({op}) with out=, where= or initial= is not traced")
    a = np.asarray(array)
    axes = tuple(range(a.ndim)) if axis is None else (axis,) if np.ndim(axis) == 0 else tuple(axis)
    axes = tuple(int(x) % a.ndim for x in axes)
    if 0 in axes:
        if op in ("and", "or") and len(axes) == a.ndim and not keepdims:
            return Undecided(op == "or")
        raise TraceError(f"a reduction ({op}) over the runs of a batch is not traced")
    if op not in _FOLDS or len(axes) != 1:
        raise TraceError(f"a reduction ({op}) over axes {axes} is not traced")
    parts = [np.take(a, k, axis=axes[0]) for k in range(a.shape[axes[0]])]
    if not parts:
        raise TraceError(f"a reduction ({op}) of nothing is not traced")
    total: Any = parts[0].view(Traced)
    for part in parts[1:]:
        total = elementwise(op, (total, part))
    return np.expand_dims(total, axes[0]) if keepdims else total


class Traced(np.ndarray):
    """A batch of one run whose values are traced (see the module docstring): an object array
    of :class:`Sym` and numbers that numpy's ufuncs and array functions trace."""

    __array_priority__ = 1000.0

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        if ufunc is np.positive and method == "__call__" and not kwargs:
            return np.asarray(inputs[0]).copy().view(Traced)
        if ufunc in (np.square, np.power) and method == "__call__" and not kwargs:
            # x ** 2 is x * x in numpy's float64 loops (and both are correctly rounded)
            if ufunc is np.power and not (isinstance(inputs[1], (int, float)) and inputs[1] == 2):
                raise TraceError(f"x ** {inputs[1]!r} is not traced")
            return elementwise("mul", (inputs[0], inputs[0]))
        op = _UFUNCS.get(ufunc)
        if op is None:
            raise TraceError(f"numpy {ufunc.__name__} is not traced")
        if method == "reduce":
            return _reduce(op, inputs[0], **kwargs)
        if method != "__call__":
            raise TraceError(f"numpy {ufunc.__name__}.{method} is not traced")
        out = kwargs.pop("out", None)
        where = kwargs.pop("where", True)
        if kwargs or (out is not None and len(out) != 1):
            raise TraceError(f"numpy {ufunc.__name__} with {', '.join(kwargs) or 'several out'} "
                             "is not traced")
        return elementwise(op, inputs, None if out is None else out[0], where)

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        if func is np.where or func is np.clip:
            if len(args) != 3 or kwargs:
                raise TraceError(f"numpy {func.__name__} is traced with three operands only")
            return elementwise("where" if func is np.where else "clip", args)
        return super().__array_function__(func, types, args, kwargs)

    def _one(self) -> Any:
        if self.size != 1:
            raise TraceError(f"a traced array of shape {self.shape} was used as one value")
        return np.asarray(self).reshape(-1)[0]

    def __bool__(self) -> bool:
        return bool(self._one())

    def __float__(self) -> float:
        return float(self._one())

    def __int__(self) -> int:
        return int(self._one())
