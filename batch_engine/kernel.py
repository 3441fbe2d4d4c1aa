"""The batch core's steady ticks, compiled: the swarm's tick traced once per scenario, emitted as
a C loop over runs, built with the system's C compiler and run through ctypes.

:class:`formation_core.batch.BatchStepper` steps the first ticks with numpy: observers start,
followers give their first commands, the report's offsets become known. From the first tick at
which nothing changes any more from one tick to the next but the values (every observer running,
every follower past its first command: :meth:`~formation_core.batch.BatchStepper.steady`), every
tick performs the same operations. This module performs those ticks for every run, on the
stepper's state (:class:`~formation_core.batch.BatchState`,
:class:`~formation_core.batch.BatchMetrics`): it runs the swarm's one tick,
:func:`formation_core.tick.tick`, once, on a batch of one run whose state, constants and tick
inputs are traced (:mod:`batch_engine.trace`); the trace is the graph of one tick of one run,
the very operations the numpy batch performs. It is emitted as the body of a loop over runs that
the compiler vectorizes (with the C library's vector sin, cos, exp, ...: libmvec), and the runs
are stepped in blocks small enough for their state to stay in cache through every tick. Which
arrays a tick carries over, and in which slots, is :func:`carried`'s one list, for the traced
state and for the numpy one alike.

What may differ from the numpy batch: the last bits of the elementary functions (libmvec's are
within 4 ulp, numpy's are its own or libm's) and hence, through the closed loop, the last
digits of the metrics (``tests/test_batch_kernel.py`` bounds them). Everything else is the same
IEEE operations in the same order: the kernel is compiled without fast-math and without
contraction into fused multiply-adds.

Without a working C compiler (``cc``/``gcc``, or ``$CC``) the batch keeps numpy for every tick.
Built kernels are kept in ``$SWARM_KERNEL_CACHE`` (default ``~/.cache/swarm-formation/kernels``),
named by a hash of their source, the compiler and this CPU's flags.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from batch_engine.trace import C_FUNCTIONS, Trace, Traced, TraceError
from formation_core import tick as tick_module
from formation_core.angles import stack_last
from formation_core.batch import BatchStepper
from formation_core.observer import ObserverMode, leader_state
from formation_core.scenario import SwarmConfig
from formation_core.tick import BatchLayout, BatchMetrics, BatchState

BLOCK = 64  # runs stepped together through every tick: their state stays in L1/L2
FLAGS = ("-O3", "-march=native", "-std=c11", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math",
         "-fno-builtin", "-fno-tree-sink", "-fopenmp-simd", "-fPIC", "-shared")
LIBS = ("-lmvec", "-lm", "-Wl,-z,defs")
TICK_INPUTS = ("dt", "ref_x", "ref_y", "ref_th", "ahead_x", "ahead_y", "ahead_th", "v_r", "w_r",
               "v_r_dot", "late")


class KernelUnavailableError(RuntimeError):
    """No compiled kernel for this scenario or machine; the reason in one line."""


class _Slots:
    """Named slots of one input space (a lane's state, a run's constants, a tick's inputs)."""

    def __init__(self) -> None:
        self.names: dict[str, int] = {}

    def add(self, name: str) -> int:
        self.names[name] = len(self.names)
        return self.names[name]

    def __len__(self) -> int:
        return len(self.names)


Outputs = list[tuple[str, int, int]]  # (space, slot, node): store node into slot of space
Carried = list[tuple[str, tuple[int, ...], int]]  # (name, shape per run, first slot)


def carried(state: BatchState, score: BatchMetrics) -> list[tuple[str, Any]]:
    """Every array a steady tick reads and leaves, by name: the state's and the report's sums
    (the same list for the numpy batch's state and for the traced one)."""
    assert state.leader_odom is not None and state.leader_twist is not None
    out: list[tuple[str, Any]] = [
        ("pose", state.pose), ("twist", state.twist), ("wheels", state.wheels),
        ("mu_hat", state.mu_hat), ("offset_world", state.offset_world),
        ("leader_twist", state.leader_twist)]
    for part in ("estimate", "leader_odom"):
        value = getattr(state, part)
        out += [(f"{part}.{name}", a) for name, a in zip(value._fields, value, strict=True)]
    if state.evidence is not None:  # its pose and wheels are the tick's: pose, wheels (_evidence)
        out += [(f"evidence.{name}", a) for name, a in zip(state.evidence._fields, state.evidence,
                                                            strict=True)
                if name not in ("pose", "wheels")]
    return out + score.carried()


def _evidence(state: BatchState) -> None:
    """The identifiers' evidence of a steady state: the pose and wheels it holds are the
    state's (every step leaves them so; a robot that does not identify never reads them)."""
    if state.evidence is not None:
        state.evidence = state.evidence._replace(pose=state.pose.copy(), wheels=state.wheels.copy())


def _put(state: BatchState, score: BatchMetrics, name: str, value: np.ndarray) -> None:
    """Array ``name`` of :func:`carried` replaced by ``value``."""
    part, _, field = name.partition(".")
    if part == "m":  # the report's sums, named as BatchMetrics names them
        setattr(score, field, value)
    elif field:
        setattr(state, part, getattr(state, part)._replace(**{field: value}))
    else:
        setattr(state, part, value)


def _symbols(t: Trace, space: str, slots: _Slots, name: str, shape: tuple[int, ...],
             sample: float | None = None) -> Traced:
    """A traced batch of one run of shape (1, *shape): one input slot per value."""
    out = np.empty((1, *shape), dtype=object)
    for index in np.ndindex(*shape):
        out[(0, *index)] = t.input(space, slots.add(f"{name}{list(index)}"), sample)[0]
    return out.view(Traced)


def _traced_state(t: Trace, slots: _Slots, lay: BatchLayout) -> tuple[BatchState, BatchMetrics]:
    """A steady state of one traced run (every observer running, every follower past its first
    command, every offset known): a run's own state, each array of :func:`carried` replaced by
    inputs of its shape; the evidence's pose and wheels are the state's (:func:`_evidence`)."""
    f = len(lay.followers)
    state = tick_module.initial_state(lay, np.zeros((1, f + 1, 3)), np.ones((1, f + 1), dtype=bool))
    state.started[:], state.stepped[:] = True, True
    z = np.zeros(1)
    state.leader_odom, state.leader_twist = leader_state(state.pose[:, 0], z, z, z, z), np.zeros((1, 2))
    score = BatchMetrics(1, f, 0)
    score.has_offset[:] = True
    for name, a in carried(state, score):
        _put(state, score, name, _symbols(t, "st", slots, name, np.shape(a)[1:]))
    _evidence(state)
    return state, score


def trace_tick(config: SwarmConfig, lay: BatchLayout, sample_dt: float
               ) -> tuple[Trace, Outputs, Carried]:
    """One steady tick of one run, traced: :func:`formation_core.tick.tick` itself, on a
    batch of one run whose state, constants and tick inputs are symbols. Returns the trace,
    its outputs (space, slot, node) and where each carried array's values are (its slots)."""
    n = len(lay.followers) + 1
    h = 1.0 / config.rate_hz
    t = Trace()
    state_slots, const_slots, tick_slots = _Slots(), _Slots(), _Slots()
    state, score = _traced_state(t, state_slots, lay)
    ctx = tick_module.TickContext(lay, h, h, _symbols(t, "cs", const_slots, "slip", (n, 2)),
                      _symbols(t, "cs", const_slots, "adaptive", (n,)) > 0.5)
    tk = {name: t.input("tk", tick_slots.add(name), {"dt": sample_dt, "late": 0.0}.get(name, 1.0))
          for name in TICK_INPUTS}
    ahead = (stack_last(tk["ahead_x"], tk["ahead_y"], tk["ahead_th"])
             if lay.leader.zoh_compensation else None)
    reference = stack_last(tk["ref_x"], tk["ref_y"], tk["ref_th"])
    inputs = tick_module.TickInputs(1, 0.0, tk["dt"], reference, ahead, tk["v_r"], tk["w_r"],
                                    tk["v_r_dot"], tk["late"] > 0.5)
    layout_before = [(name, np.shape(a)[1:]) for name, a in carried(state, score)]
    tick_module.tick(ctx, state, score, inputs)
    outputs: Outputs = []
    where: Carried = []
    for (name, a), (before, shape) in zip(carried(state, score), layout_before, strict=True):
        if (name, np.shape(a)[1:]) != (before, shape):
            raise TraceError(f"a tick changed the shape of {name}: {shape} -> {np.shape(a)[1:]}")
        where.append((name, shape, state_slots.names.get(f"{name}{[0] * len(shape)}", 0)))  # none: empty
        for index in np.ndindex(*shape):
            node = t.lift(np.asarray(a)[(0, *index)]).index
            outputs.append(("st", state_slots.names[f"{name}{list(index)}"], node))
    return t, outputs, where


def c_source(t: Trace, outputs: Outputs) -> str:
    """The kernel: every run of [lo, hi) through ``ticks`` ticks, BLOCK runs at a time (hi - lo
    a multiple of BLOCK: see :func:`call`)."""
    decls = []
    for name, arity in sorted(C_FUNCTIONS.items()):
        params = ", ".join(["double"] * arity)
        decls.append(f"#pragma omp declare simd notinbranch\n"
                     f"__attribute__((const)) double {name}({params});")
    body = t.emit_c(outputs, "b", {"tk"})
    body = "\n".join("        " + line for line in body.splitlines())
    return f"""/* generated by batch_engine.kernel from the traced laws: do not edit */
{chr(10).join(decls)}

void swarm_tick(long stride, long lo, long hi, long ticks, long width,
                const double *restrict tick, double *restrict st, const double *restrict cs)
{{
    for (long b0 = lo; b0 < hi; b0 += {BLOCK}) {{
        for (long k = 0; k < ticks; k++) {{
            const double *restrict tk = tick + k * width;
#pragma omp simd
            for (long b = b0; b < b0 + {BLOCK}; b++) {{
{body}
            }}
        }}
    }}
}}
"""


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@cache
def _machine_tag() -> str:
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line
                break
    except OSError:
        pass
    return hashlib.sha256(flags.encode()).hexdigest()[:12]


def cache_dir() -> Path:
    """``$SWARM_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/swarm-formation/kernels``, else under
    ``~/.cache``."""
    root = os.environ.get("SWARM_KERNEL_CACHE")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no HOME and no passwd entry (a bare container)
            raise KernelUnavailableError("no kernel cache: set SWARM_KERNEL_CACHE or HOME") from None
    return Path(base) / "swarm-formation" / "kernels"


_LOADED: dict[str, Any] = {}


def _library(source: str) -> tuple[str, Path]:
    """The compiler and the cached library of ``source``."""
    cc = _compiler()
    if cc is None:
        raise KernelUnavailableError("no C compiler (cc, gcc or $CC) on PATH")
    key = hashlib.sha256("\0".join([source, cc, *FLAGS, *LIBS, _machine_tag()]).encode()).hexdigest()[:20]
    return cc, cache_dir() / f"swarm_tick_{key}.so"


def is_built(source: str) -> bool:
    """Whether the kernel of ``source`` is loaded or in the cache (no compiler: False)."""
    try:
        _, library = _library(source)
        return str(library) in _LOADED or library.exists()
    except (KernelUnavailableError, OSError):
        return False


BUILD_TIMEOUT_S = 600.0


def build(source: str) -> Any:
    """The compiled kernel of ``source`` (built once per machine, then loaded from the cache).

    A cached library that does not load (truncated by a crash, say) is built again once."""
    cc, library = _library(source)
    key = str(library)
    if key in _LOADED:
        return _LOADED[key]
    for attempt in (0, 1):
        if not _exists(library):
            _compile(cc, source, library)
        try:
            lib = ctypes.CDLL(str(library))
            fn = lib.swarm_tick
            break
        except (OSError, AttributeError) as error:
            if attempt:
                raise KernelUnavailableError(f"could not load {library.name}: {error}") from None
            try:
                library.unlink(missing_ok=True)
            except OSError as unlinked:
                raise KernelUnavailableError(f"could not load {library.name} nor replace it: "
                                             f"{unlinked.strerror or unlinked}") from None
    fn.restype = None
    fn.argtypes = [ctypes.c_long] * 5 + [ctypes.c_void_p] * 3
    _LOADED[key] = fn
    return fn


def _exists(library: Path) -> bool:
    try:
        return library.exists()
    except OSError as error:  # a cache directory this user may not search
        raise KernelUnavailableError(f"kernel cache {library.parent}: {error.strerror or error}") from None


def _compile(cc: str, source: str, library: Path) -> None:
    """Build ``source`` into ``library`` (atomically: a reader never sees half a library)."""
    directory = library.parent
    name = Path(cc).name
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=directory) as work:
            c_file = Path(work) / "kernel.c"
            c_file.write_text(source)
            out = Path(work) / "kernel.so"
            done = subprocess.run([cc, *FLAGS, "-o", str(out), str(c_file), *LIBS],
                                  capture_output=True, text=True, errors="replace", check=False,
                                  timeout=BUILD_TIMEOUT_S)
            if done.returncode != 0:
                first = (done.stderr.strip().splitlines() or ["no message"])[0]
                raise KernelUnavailableError(f"{name} could not build the kernel: {first}")
            os.replace(out, library)
    except subprocess.TimeoutExpired:
        raise KernelUnavailableError(
            f"{name} took over {BUILD_TIMEOUT_S:.0f} s to build the kernel") from None
    except OSError as error:
        raise KernelUnavailableError(f"kernel cache {directory}: {error.strerror or error}") from None


@dataclass
class Kernel:
    """A scenario's traced tick and its compiled loop: where each carried array's values are
    among the lane's state slots (``carried``), and how many slots there are of each space."""

    trace: Trace
    function: Any
    carried: Carried
    state_slots: int
    const_slots: int


_KERNELS: dict[str, Kernel] = {}


@dataclass
class Source:
    """A scenario's traced tick and the C of its kernel."""

    trace: Trace
    outputs: Outputs
    carried: Carried
    text: str

    @property
    def nodes(self) -> int:
        """The operations of one tick of one run (live nodes of the trace)."""
        return len(self.trace.live([node for _, _, node in self.outputs]))


def source_for(config: SwarmConfig, lay: BatchLayout, sample_dt: float) -> Source:
    """The traced steady tick of ``config`` and its kernel's C; KernelUnavailableError if a law
    does something the tracer does not take."""
    try:
        t, outputs, where = trace_tick(config, lay, sample_dt)
    except (TraceError, TypeError, ValueError) as error:  # an operation the tracer does not take
        line = (str(error).splitlines() or [type(error).__name__])[0]
        raise KernelUnavailableError(f"the laws could not be traced: {line}") from None
    return Source(t, outputs, where, c_source(t, outputs))


# What building a kernel costs, per live node of its trace, rounded up: gcc 12 -O3 on this
# project's 2-core VM took 0.4-0.7 ms per node (triangle.yaml: 1741 nodes then, 0.7 s; wedge8.yaml:
# 3989 nodes, 2.5 s; now 1727 and 3955; `swarm bench batch` prints it).
BUILD_S_PER_NODE = 1e-3


def kernel_for(config: SwarmConfig, lay: BatchLayout, sample_dt: float,
               build_budget_s: float | None = None) -> Kernel:
    """The compiled steady tick of ``config`` (traced and built once per process and scenario).

    ``build_budget_s``: if the kernel is not built yet and building it would take longer than
    this (estimated from its size), raise :class:`KernelUnavailableError` rather than build it.
    """
    key = repr(config)
    found = _KERNELS.get(key)
    if found is not None:
        return found
    if _compiler() is None:
        raise KernelUnavailableError("no C compiler (cc, gcc or $CC) on PATH")
    mixed = lay.uniform()
    if mixed:
        raise KernelUnavailableError(f"{mixed}: the compiled kernel steps a swarm of one kind "
                                     "with constant slip; numpy steps this one")
    if config.reference_profile is None:
        raise KernelUnavailableError("the leader has no reference (it stands): numpy steps it")
    first = lay.followers[0] if lay.followers else None
    if first is not None and first.observer_mode is ObserverMode.PAPER:
        raise KernelUnavailableError("the printed observer (mode: paper) runs in numpy only")
    source = source_for(config, lay, sample_dt)
    if build_budget_s is not None and not is_built(source.text):
        cost = BUILD_S_PER_NODE * source.nodes
        if cost > build_budget_s:
            raise KernelUnavailableError(
                f"not built yet, and building it (~{cost:.0f} s) would take longer than numpy's "
                f"ticks (~{build_budget_s:.1f} s); engine 'compiled' builds it")
    slots = sum(int(np.prod(shape)) for _, shape, _ in source.carried)
    consts = len(source.trace.inputs.get("cs", []))
    kernel = Kernel(source.trace, build(source.text), source.carried, slots, consts)
    _KERNELS[key] = kernel
    return kernel


def numpy_seconds(runs: int, robots: int, ticks: int) -> float:
    """A rough estimate of what the numpy batch takes for these ticks on this project's VM: about
    1 ms of overhead per tick plus 2e6 robot-steps/s (docs/batch.md)."""
    return ticks * (1e-3 + runs * robots / 2e6)


def tick_inputs(stepper: BatchStepper, first_tick: int, ticks: int) -> np.ndarray:
    """(ticks, width): the :class:`~formation_core.tick.TickInputs` of ticks first_tick ..
    first_tick + ticks - 1 (the stepper's own), in the order of :data:`TICK_INPUTS`."""
    out = np.empty((ticks, len(TICK_INPUTS)))
    for row, k in enumerate(range(first_tick, first_tick + ticks)):
        i = stepper.inputs(k)
        ahead = i.reference_pose if i.reference_ahead is None else i.reference_ahead
        values = (i.t_s - i.t_prev_s, *i.reference_pose, *ahead, i.v_r, i.omega_r, i.v_r_dot,
                  1.0 if i.late else 0.0)
        out[row] = values
    return out


def run(kernel: Kernel, state: BatchState, score: BatchMetrics, slip: np.ndarray, adaptive: np.ndarray,
        ticks: np.ndarray) -> None:
    """Step ``state`` and ``score`` (the numpy batch's) through ``ticks``: every array of
    :func:`carried` is loaded into the lanes and replaced by the lanes' values after the last."""
    if not kernel.trace.guards_hold({"tk": ticks.T}):
        raise KernelUnavailableError("a law takes another branch at some tick than where it was traced")
    b = state.pose.shape[0]
    arrays = dict(carried(state, score))
    st = np.empty((kernel.state_slots, b))
    for name, shape, first in kernel.carried:
        size = int(np.prod(shape))
        st[first:first + size] = np.reshape(arrays[name], (b, size)).T
    cs = np.concatenate([np.reshape(slip, (b, -1)), np.reshape(adaptive, (b, -1))], axis=1).T
    assert cs.shape[0] == kernel.const_slots
    new = call(kernel.function, st, cs, ticks)
    for name, shape, first in kernel.carried:
        size = int(np.prod(shape))
        _put(state, score, name, np.ascontiguousarray(new[first:first + size].T).reshape(b, *shape))
    _evidence(state)


def call(function: Any, st: np.ndarray, cs: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Run a built kernel on lanes ``st`` (slots, lanes) with constants ``cs`` (slots, lanes)
    through ``ticks`` (ticks, width); the lanes' new state.

    The lanes are padded to a multiple of BLOCK with copies of the last, so that every lane
    takes the loop's vector path (the same elementary functions, libmvec's, for every lane: a
    run's results do not depend on where in a batch it runs) and the kernel needs no remainder
    loop."""
    lanes = st.shape[1]
    width = -(-lanes // BLOCK) * BLOCK
    pad = [(0, 0), (0, width - lanes)]
    # C order whatever the callers' (np.pad keeps a transposed array's Fortran order)
    st_p = np.ascontiguousarray(np.pad(st, pad, mode="edge") if width != lanes else st)
    cs_p = np.ascontiguousarray(np.pad(cs, pad, mode="edge") if width != lanes else cs)
    tick = np.ascontiguousarray(ticks, dtype=float)
    function(width, 0, width, tick.shape[0], tick.shape[1], tick.ctypes.data, st_p.ctypes.data,
             cs_p.ctypes.data)
    return st_p[:, :lanes]
