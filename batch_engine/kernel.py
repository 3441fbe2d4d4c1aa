"""The batch core's steady ticks, compiled: the laws traced once per scenario, emitted as a C loop
over runs, built with the system's C compiler and run through ctypes.

:class:`formation_core.batch.BatchStepper` steps the first ticks with numpy: observers start,
followers give their first commands, the report's offsets become known. From the first tick at
which nothing changes any more from one tick to the next but the values (every observer running,
every follower past its first command: :meth:`~formation_core.batch.BatchStepper.steady`), every
tick performs the same operations. This module performs those ticks for every run, on the
stepper's state (:class:`~formation_core.batch.BatchState`,
:class:`~formation_core.batch.BatchMetrics`): it calls the very law functions the numpy batch
calls (:mod:`formation_core.kinematics`, :mod:`~formation_core.leader`,
:mod:`~formation_core.observer`, :mod:`~formation_core.follower`, :mod:`~formation_core.metrics`,
:mod:`formation_core.steps`), on a batch of one run whose values are traced
(:mod:`batch_engine.trace`), in the order :meth:`~formation_core.batch.BatchStepper.step` calls
them; the trace is the graph of one tick of one run. It is emitted as the body of a loop over
runs that the compiler vectorizes (with the C library's vector sin, cos, exp, ...: libmvec), and
the runs are stepped in blocks small enough for their state to stay in cache through every tick.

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
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from batch_engine.trace import C_FUNCTIONS, Trace, TraceError
from formation_core import metrics
from formation_core.adaptation import SlipEvidence
from formation_core.angles import components, stack_last
from formation_core.batch import BatchLayout, BatchMetrics, BatchState
from formation_core.follower import FollowerMode, target_of
from formation_core.kinematics import integrate_pose, plant_wheels, unicycle_step
from formation_core.observer import EstimateArrays, carry, leader_state, observer_update
from formation_core.scenario import SwarmConfig
from formation_core.steps import follower_step, leader_step

BLOCK = 64  # runs stepped together through every tick: their state stays in L1/L2
FLAGS = ("-O3", "-march=native", "-std=c11", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math",
         "-fno-builtin", "-fno-tree-sink", "-fopenmp-simd", "-fPIC", "-shared")
LIBS = ("-lmvec", "-lm", "-Wl,-z,defs")
ESTIMATE_FIELDS = ("x", "y", "th", "rx", "ry", "rth", "v", "vr", "w", "wr")
TICK_INPUTS = ("dt", "ref_x", "ref_y", "target_x", "target_y", "target_th", "v_r", "w_r",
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


def _identifying(lay: BatchLayout) -> bool:
    return lay.leader.identifier is not None or any(r.identifier is not None for r in lay.followers)


def _state_slots(n: int, f: int, identifying: bool) -> _Slots:
    """A lane's state; with slip identification, each robot's travel sums (its evidence's pose
    and held wheels are the pose and wheels slots of the tick before)."""
    s = _Slots()
    for j in range(n):
        for c in range(3):
            s.add(f"pose{j}.{c}")
        for part in ("twist", "wheels", "mu", *(("evc", "evm") if identifying else ())):
            for c in range(2):
                s.add(f"{part}{j}.{c}")
    for node in [*(f"est{i}" for i in range(f)), "lodom"]:
        for name in ESTIMATE_FIELDS:
            s.add(f"{node}.{name}")
    s.add("ltwist.0"), s.add("ltwist.1")
    for i in range(f):
        s.add(f"off{i}.0"), s.add(f"off{i}.1")
    s.add("m.leader"), s.add("m.leader_late")
    for i in range(f):
        s.add(f"m.form{i}"), s.add(f"m.form_late{i}")
    return s


def _const_slots(n: int) -> _Slots:
    s = _Slots()
    for j in range(n):
        s.add(f"slip{j}.0"), s.add(f"slip{j}.1"), s.add(f"adaptive{j}")
    return s


def _tick_slots() -> _Slots:
    s = _Slots()
    for name in TICK_INPUTS:
        s.add(name)
    return s


def _estimate(get: Callable[[str], Any], node: str) -> EstimateArrays:
    x, y, th, rx, ry, rth, v, vr, w, wr = (get(f"{node}.{k}") for k in ESTIMATE_FIELDS)
    return EstimateArrays(stack_last(x, y, th), stack_last(rx, ry, rth), v, vr, w, wr)


def _fields(e: EstimateArrays) -> list[Any]:
    return [*components(e.pose), *components(e.pose_rate), e.v, e.v_rate, e.omega, e.omega_rate]


def _sources(nodes: list[EstimateArrays], index: np.ndarray) -> EstimateArrays:
    """The estimates of nodes ``index`` stacked along a source axis, as the numpy batch
    gathers them: poses (1, S, 3), scalars (1, S)."""
    picked = [nodes[int(j)] for j in index]
    return EstimateArrays(*(np.stack([getattr(e, name) for e in picked], axis=-2 if k < 2 else -1)
                            for k, name in enumerate(EstimateArrays._fields)))


Outputs = list[tuple[str, int, int]]  # (space, slot, node): store node into slot of space


def _held(slip: Any) -> Callable[[float, Any, Any], Any]:
    """The slip field of a run: its constant (traced) slip, wherever and whenever."""
    return lambda _t, _x, _y: slip


def trace_tick(config: SwarmConfig, lay: BatchLayout, sample_dt: float) -> tuple[Trace, Outputs]:
    """One steady tick of one run, traced: the graph and its outputs (space, slot, node). Every
    value is a traced batch of one run, (1,) or (1, k), as the numpy batch's are (B,), (B, k)."""
    leader, followers = lay.leader, lay.followers
    n, f = len(followers) + 1, len(followers)
    h = 1.0 / config.rate_hz
    substep = h
    geometry = leader.geometry
    identifying = _identifying(lay)
    state, consts, ticks = _state_slots(n, f, identifying), _const_slots(n), _tick_slots()
    t = Trace()
    # traced arrays stand where the laws take a batch's arrays: typed Any here
    st: dict[str, Any] = {name: t.input("st", slot) for name, slot in state.names.items()}
    cs: dict[str, Any] = {name: t.input("cs", slot) for name, slot in consts.names.items()}
    samples = {"dt": sample_dt, "late": 0.0}
    tk: dict[str, Any] = {name: t.input("tk", slot, samples.get(name, 1.0))
                          for name, slot in ticks.names.items()}
    new: dict[str, Any] = {}

    def evidence(j: int) -> SlipEvidence | None:
        """Robot j's identifier evidence: its sums, and its pose and wheels of the last tick."""
        if not identifying:
            return None
        return SlipEvidence(*(stack_last(*(st[f"{part}{j}.{c}"] for c in range(k)))
                              for part, k in (("evc", 2), ("evm", 2), ("pose", 3), ("wheels", 2))))

    evidences = [evidence(j) for j in range(n)]
    news: list[SlipEvidence | None] = []

    # 1. plants to t
    pose, twist = [], []
    for j in range(n):
        p, v, w = integrate_pose(stack_last(*(st[f"pose{j}.{c}"] for c in range(3))),
                                 st[f"twist{j}.0"], st[f"twist{j}.1"],
                                 stack_last(st[f"wheels{j}.0"], st[f"wheels{j}.1"]),
                                 _held(stack_last(cs[f"slip{j}.0"], cs[f"slip{j}.1"])), geometry,
                                 0.0, tk["dt"], substep)
        pose.append(p)
        twist.append((v, w))
    # 2. observers to t from what was stamped t - h, then the leader's odometry at t
    estimates: list[EstimateArrays] = []
    if f:
        gains = followers[0].observer_gains
        assert gains is not None
        nodes = [_estimate(st.__getitem__, "lodom"),
                 *(_estimate(st.__getitem__, f"est{i}") for i in range(f))]
        later = [carry(e, tk["dt"]) for e in nodes]
        for i in range(f):
            own = nodes[1 + i]
            estimates.append(observer_update(own, lay.weights[i], _sources(nodes, lay.sources[i]),
                                             _sources(later, lay.sources[i]), gains, tk["dt"]))
    lv, lw = twist[0]
    odom = leader_state(pose[0], lv, lw, (lv - st["ltwist.0"]) / h, (lw - st["ltwist.1"]) / h)
    # 3. controllers: the leader, then every follower
    lgains = leader.leader_gains
    assert lgains is not None
    target = stack_last(tk["target_x"], tk["target_y"], tk["target_th"])  # R_r, ahead with ZOH
    mu0 = stack_last(st["mu0.0"], st["mu0.1"])
    step = leader_step(mu0, pose[0], lv, lw, target, tk["v_r"], tk["w_r"], tk["v_r_dot"],
                       gains=lgains, mode=lay.leader_law, geometry=geometry,
                       horizon_s=0.5 * h if leader.zoh_compensation else 0.0, dt_s=h,
                       adapt=cs["adaptive0"] > 0.5, reference_ahead=target,
                       identify=leader.identifier, evidence=evidences[0])
    news.append(step.evidence)
    wheels = [plant_wheels(step.v_command, step.omega_command, geometry)]
    mus = [components(step.next_slip_estimate)]
    offsets = []
    if f:
        first = followers[0]
        fgains = first.follower_gains
        assert fgains is not None
        for i, e in enumerate(estimates):
            tx, ty, tth, tv, tw, ox, oy = target_of(
                *components(e.pose), e.v, e.omega, e.v_rate, e.omega_rate,
                lay.offsets[i, 0], lay.offsets[i, 1], first.offset_frame)
            offsets.append((ox, oy))
            (v, w), mu = twist[1 + i], stack_last(st[f"mu{1 + i}.0"], st[f"mu{1 + i}.1"])
            fstep = follower_step(mu, pose[1 + i], v, w, stack_last(tx, ty, tth), tv, tw,
                                  gains=fgains, mode=FollowerMode.ADAPTIVE, geometry=geometry,
                                  horizon_s=0.5 * h if first.zoh_compensation else 0.0, dt_s=h,
                                  adapt=cs[f"adaptive{1 + i}"] > 0.5,
                                  max_error_m=first.adaptation_max_error_m,
                                  identify=first.identifier, evidence=evidences[1 + i])
            news.append(fstep.evidence)
            wheels.append(plant_wheels(fstep.v_command, fstep.omega_command, geometry))
            mus.append(components(fstep.next_slip_estimate))
    # 4. the report's sums of squares
    late = tk["late"] > 0.5
    xy = [components(p)[:2] for p in pose]
    e0 = metrics.position_error(stack_last(*xy[0]), stack_last(tk["ref_x"], tk["ref_y"]))
    sq0 = e0 * e0
    new["m.leader"] = st["m.leader"] + sq0
    new["m.leader_late"] = np.where(late, st["m.leader_late"] + sq0, st["m.leader_late"])
    for i, (ox, oy) in enumerate(offsets):
        gap = (xy[0][0] - xy[1 + i][0], xy[0][1] - xy[1 + i][1])
        ei = metrics.position_error(stack_last(gap[0] + ox, gap[1] + oy), 0.0)
        sq = ei * ei
        new[f"m.form{i}"] = st[f"m.form{i}"] + sq
        new[f"m.form_late{i}"] = np.where(late, st[f"m.form_late{i}"] + sq, st[f"m.form_late{i}"])
        new[f"off{i}.0"], new[f"off{i}.1"] = ox, oy

    for j in range(n):
        for c, value in enumerate(components(pose[j])):
            new[f"pose{j}.{c}"] = value
        for c, (v, u, m) in enumerate(zip(twist[j], components(wheels[j]), mus[j], strict=True)):
            new[f"twist{j}.{c}"], new[f"wheels{j}.{c}"], new[f"mu{j}.{c}"] = v, u, m
    for j, ev in enumerate(news):
        if ev is not None:
            for c, (sc, sm) in enumerate(zip(components(ev.commanded), components(ev.measured),
                                             strict=True)):
                new[f"evc{j}.{c}"], new[f"evm{j}.{c}"] = sc, sm
    for i, e in enumerate(estimates):
        for name, value in zip(ESTIMATE_FIELDS, _fields(e), strict=True):
            new[f"est{i}.{name}"] = value
    for name, value in zip(ESTIMATE_FIELDS, _fields(odom), strict=True):
        new[f"lodom.{name}"] = value
    new["ltwist.0"], new["ltwist.1"] = lv, lw
    outputs = [("st", slot, t.lift(new[name]).index) for name, slot in state.names.items()]
    return t, outputs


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
    """A scenario's traced tick and its compiled loop."""

    trace: Trace
    function: Any
    state: _Slots
    consts: _Slots
    ticks: _Slots


_KERNELS: dict[str, Kernel] = {}


@dataclass
class Source:
    """A scenario's traced tick and the C of its kernel."""

    trace: Trace
    outputs: Outputs
    text: str

    @property
    def nodes(self) -> int:
        """The operations of one tick of one run (live nodes of the trace)."""
        return len(self.trace.live([node for _, _, node in self.outputs]))


def source_for(config: SwarmConfig, lay: BatchLayout, sample_dt: float) -> Source:
    """The traced steady tick of ``config`` and its kernel's C; KernelUnavailableError if a law
    does something the tracer does not take."""
    try:
        t, outputs = trace_tick(config, lay, sample_dt)
    except (TraceError, TypeError, ValueError) as error:  # an operation the tracer does not take
        line = (str(error).splitlines() or [type(error).__name__])[0]
        raise KernelUnavailableError(f"the laws could not be traced: {line}") from None
    return Source(t, outputs, c_source(t, outputs))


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
    if first is not None and not first.delay_aware:
        raise KernelUnavailableError("the printed observer (delay_aware: false) runs in numpy only")
    source = source_for(config, lay, sample_dt)
    if build_budget_s is not None and not is_built(source.text):
        cost = BUILD_S_PER_NODE * source.nodes
        if cost > build_budget_s:
            raise KernelUnavailableError(
                f"not built yet, and building it (~{cost:.0f} s) would take longer than numpy's "
                f"ticks (~{build_budget_s:.1f} s); engine 'compiled' builds it")
    n, f = len(lay.followers) + 1, len(lay.followers)
    kernel = Kernel(source.trace, build(source.text), _state_slots(n, f, _identifying(lay)),
                    _const_slots(n), _tick_slots())
    _KERNELS[key] = kernel
    return kernel


def numpy_seconds(runs: int, robots: int, ticks: int) -> float:
    """A rough estimate of what the numpy batch takes for these ticks on this project's VM: about
    1 ms of overhead per tick plus 2e6 robot-steps/s (docs/batch.md)."""
    return ticks * (1e-3 + runs * robots / 2e6)


def tick_inputs(config: SwarmConfig, lay: BatchLayout, ref_pose: np.ndarray, ref_vel: np.ndarray,
                first_tick: int, ticks: int, late_tick: int) -> np.ndarray:
    """(ticks, width): what ticks first_tick .. first_tick + ticks - 1 share, computed as the
    numpy batch computes it (the period as t - t_prev, v_r' as a backward difference, the
    reference half a period ahead with ZOH compensation)."""
    h = 1.0 / config.rate_hz
    names = _tick_slots().names
    out = np.empty((ticks, len(names)))
    for row, k in enumerate(range(first_tick, first_tick + ticks)):
        t, t_prev = k * h, (k - 1) * h
        v_r, w_r = ref_vel[k]
        target = (unicycle_step(ref_pose[k], v_r, w_r, 0.5 * h) if lay.leader.zoh_compensation
                  else ref_pose[k])
        values = {"dt": t - t_prev, "ref_x": ref_pose[k, 0], "ref_y": ref_pose[k, 1],
                  "target_x": target[0], "target_y": target[1], "target_th": target[2],
                  "v_r": v_r, "w_r": w_r, "v_r_dot": (v_r - ref_vel[k - 1, 0]) / h,
                  "late": 1.0 if k >= late_tick else 0.0}
        out[row] = [values[name] for name in names]
    return out


def run(kernel: Kernel, state: BatchState, score: BatchMetrics, slip: np.ndarray, adaptive: np.ndarray,
        ticks: np.ndarray) -> None:
    """Step ``state`` and ``score`` (the numpy batch's, updated in place) through ``ticks``."""
    if not kernel.trace.guards_hold({"tk": ticks.T}):
        raise KernelUnavailableError("a law takes another branch at some tick than where it was traced")
    b = state.pose.shape[0]
    n = state.pose.shape[1]
    f = n - 1
    columns = _columns(state, score, f)
    st = np.empty((len(kernel.state), b))
    for name, slot in kernel.state.names.items():
        st[slot] = columns[name]
    cs = np.empty((len(kernel.consts), b))
    for j in range(n):
        cs[kernel.consts.names[f"slip{j}.0"]] = slip[:, j, 0]
        cs[kernel.consts.names[f"slip{j}.1"]] = slip[:, j, 1]
        cs[kernel.consts.names[f"adaptive{j}"]] = adaptive[:, j]
    _store(call(kernel.function, st, cs, ticks), kernel.state, columns, state)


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
    st_p = np.pad(st, pad, mode="edge") if width != lanes else np.ascontiguousarray(st)
    cs_p = np.pad(cs, pad, mode="edge") if width != lanes else np.ascontiguousarray(cs)
    tick = np.ascontiguousarray(ticks, dtype=float)
    function(width, 0, width, tick.shape[0], tick.shape[1], tick.ctypes.data, st_p.ctypes.data,
             cs_p.ctypes.data)
    return st_p[:, :lanes]


def _columns(state: BatchState, score: BatchMetrics, f: int) -> dict[str, np.ndarray]:
    """Each state slot's values in the numpy batch's state (views)."""
    get: dict[str, np.ndarray] = {}
    n = f + 1
    for j in range(n):
        for c in range(3):
            get[f"pose{j}.{c}"] = state.pose[:, j, c]
        for c in range(2):
            get[f"twist{j}.{c}"] = state.twist[:, j, c]
            get[f"wheels{j}.{c}"] = state.wheels[:, j, c]
            get[f"mu{j}.{c}"] = state.mu_hat[:, j, c]
            if state.evidence is not None:
                get[f"evc{j}.{c}"] = state.evidence.commanded[:, j, c]
                get[f"evm{j}.{c}"] = state.evidence.measured[:, j, c]
    assert state.leader_odom is not None and state.leader_twist is not None
    nodes: list[tuple[str, EstimateArrays, int | None]] = [
        *((f"est{i}", state.estimate, i) for i in range(f)), ("lodom", state.leader_odom, None)]
    for node, e, col in nodes:
        for k, name in enumerate(ESTIMATE_FIELDS):
            get[f"{node}.{name}"] = _estimate_column(e, col, k)
    get["ltwist.0"] = state.leader_twist[:, 0]
    get["ltwist.1"] = state.leader_twist[:, 1]
    for i in range(f):
        get[f"off{i}.0"] = state.offset_world[:, i, 0]
        get[f"off{i}.1"] = state.offset_world[:, i, 1]
        get[f"m.form{i}"] = score.formation[:, i]
        get[f"m.form_late{i}"] = score.formation_late[:, i]
    get["m.leader"] = score.leader
    get["m.leader_late"] = score.leader_late
    return get


def _estimate_column(e: EstimateArrays, col: int | None, k: int) -> np.ndarray:
    """Field k of ESTIMATE_FIELDS of follower ``col`` (None: a (B, ...) leader state)."""
    pick = (lambda a: a) if col is None else (lambda a: a[:, col])
    if k < 3:
        return pick(e.pose)[..., k]
    if k < 6:
        return pick(e.pose_rate)[..., k - 3]
    return pick((e.v, e.v_rate, e.omega, e.omega_rate)[k - 6])


def _store(st: np.ndarray, slots: _Slots, columns: dict[str, np.ndarray], state: BatchState) -> None:
    """The kernel's lanes back into the numpy batch's state, through the views of
    :func:`_columns`; the leader's last odometry and twist, which the batch replaces rather than
    updates, as new arrays."""
    for name, slot in slots.names.items():
        if not name.startswith(("lodom.", "ltwist.")):
            columns[name][...] = st[slot]
    fields = [st[slots.names[f"lodom.{name}"]] for name in ESTIMATE_FIELDS]
    state.leader_odom = EstimateArrays(np.stack(fields[0:3], axis=-1), np.stack(fields[3:6], axis=-1),
                                       *fields[6:])
    state.leader_twist = np.stack([st[slots.names["ltwist.0"]], st[slots.names["ltwist.1"]]], axis=-1)
    if state.evidence is not None:  # the pose and wheels of the last tick, as a step leaves them
        state.evidence.pose[...] = state.pose
        state.evidence.wheels[...] = state.wheels
