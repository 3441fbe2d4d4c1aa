"""The compiled batch engine (batch_engine/): its kernel (batch_engine/kernel.py), the tracer it is
built from (batch_engine/trace.py) and the engine choice (batch_engine/simulate.py).

The kernel must give the numpy batch's results (which tests/test_batch.py ties to the model and to
the graph's bags) up to the last bits of the elementary functions, must refuse in one line what
it cannot run, and ``auto`` must then keep numpy and say why. The tracer must give the laws'
own values when its graph is evaluated, and C that computes the same as numpy, NaN included.
The laws must not know the engine: formation_core imports none of it.
"""
from __future__ import annotations

import ast
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import swarm
from test_batch import GRAPH_TOLERANCE_M, METRICS, config

import formation_core
from batch_engine import kernel as batch_kernel
from batch_engine import simulate_batch, trace
from bringup_scripts.report import golden
from formation_core import batch
from formation_core import metrics as formation_metrics
from formation_core.angles import components, stack_last, wrap_angle
from formation_core.batch import BatchError, monte_carlo, runs_of
from formation_core.follower import FollowerMode, follower_law
from formation_core.kinematics import unicycle_step
from formation_core.leader import LeaderMode, leader_law, tracking_error

# Compiled against numpy batch, metrics and slip estimates [m, -]. The difference is libmvec's
# sin/cos/exp against numpy's in the last bits, carried through the closed loop: measured <= 2.3e-13
# (metrics) and 1.1e-12 (slip estimate) over 20 s on every shipped topology with Monte Carlo
# perturbations; a fixed-mode run at slip ~2, whose leader loses the reference (RMSE ~2.8 m),
# amplifies it to ~3e-9 relative (measured), hence a relative bound beside the absolute one.
ENGINE_ATOL, ENGINE_RTOL = 1e-10, 1e-7
RESULTS = (*METRICS, "follower_rmse_m", "slip_estimate_final")


@pytest.fixture(autouse=True)
def fresh_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test sees kernels built or loaded by itself (the on-disk cache is the session's)."""
    monkeypatch.setattr(batch_kernel, "_KERNELS", {})


def assert_same_results(got: batch.BatchResult, want: batch.BatchResult, atol: float,
                        rtol: float = 0.0) -> None:
    for key in RESULTS:
        a, b = np.asarray(getattr(got, key)), np.asarray(getattr(want, key))
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=key)


# (a) the compiled kernel gives the numpy batch's results


@pytest.mark.parametrize("name", ["leader.yaml", "triangle.yaml", "rectangle.yaml", "pentagon.yaml"])
def test_compiled_is_the_numpy_batch_on_every_shipped_topology(name: str) -> None:
    cfg = config(name)
    n = len(cfg.robots)
    rng = np.random.default_rng(7)
    slip = rng.uniform(1.0, 2.0, size=(8, n, 2))
    adaptive = rng.random((8, n)) < 0.5  # fixed and adaptive robots side by side, run by run
    runs = monte_carlo(runs_of(cfg, 8, slip=slip, adaptive=adaptive), 2, seed=3)
    compiled = simulate_batch(runs, 12.0, engine="compiled")
    numpy = simulate_batch(runs, 12.0, engine="numpy")
    assert compiled.engine == "compiled" and numpy.engine == "numpy"
    assert compiled.compiled_from_tick is not None and 0 < compiled.compiled_from_tick < 12 * cfg.rate_hz
    assert compiled.robot_steps == numpy.robot_steps
    assert_same_results(compiled, numpy, ENGINE_ATOL, ENGINE_RTOL)
    assert np.ptp(compiled.leader_rmse_m) > 1e-3  # the runs differ: lanes are not mixed up unseen


def test_compiled_lanes_are_independent_of_the_block_they_run_in() -> None:
    """A run gives the same bits alone, in a batch smaller than a block and in one spanning
    several blocks with a ragged last block: lanes never read each other."""
    cfg = config("triangle.yaml")
    runs = monte_carlo(runs_of(cfg, 1), batch_kernel.BLOCK * 2 + 5, seed=11)
    whole = simulate_batch(runs, 3.0, engine="compiled")
    for b in (0, batch_kernel.BLOCK - 1, batch_kernel.BLOCK * 2 + 4):
        one = batch.BatchRuns(cfg, runs.slip[b:b + 1], runs.adaptive[b:b + 1], runs.initial_pose[b:b + 1])
        alone = simulate_batch(one, 3.0, engine="compiled")
        for key in RESULTS:
            np.testing.assert_array_equal(np.asarray(getattr(alone, key))[0],
                                          np.asarray(getattr(whole, key))[b], err_msg=f"{key} run {b}")


@pytest.mark.parametrize("name", sorted(golden.SCENARIOS))
def test_compiled_metrics_match_the_graph_of_the_golden_bags(name: str) -> None:
    """bags/golden/*.json: `swarm report` of lockstep graph runs, against the compiled kernel."""
    topology, duration = golden.SCENARIOS[name]
    graph = json.loads((golden.GOLDEN_DIR / f"{name}.json").read_text())
    result = simulate_batch(runs_of(config(topology)), duration, engine="compiled")
    assert result.engine == "compiled"
    compared = [key for key in METRICS if key in graph]
    assert "leader_rmse_m" in compared
    for key in compared:
        assert getattr(result, key)[0] == pytest.approx(graph[key], rel=0.0, abs=GRAPH_TOLERANCE_M), key


# (b) what the kernel cannot run is refused in one line; auto keeps numpy and says why


def test_without_a_compiler_auto_keeps_numpy_and_compiled_refuses(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(batch_kernel, "_compiler", lambda: None)
    monkeypatch.setattr(batch_kernel, "_LOADED", {})
    runs = runs_of(config("triangle.yaml"), 2)
    auto = simulate_batch(runs, 2.0)
    assert auto.engine == "numpy" and "no C compiler" in auto.engine_note
    assert_same_results(auto, simulate_batch(runs, 2.0, engine="numpy"), 0.0)
    with pytest.raises(BatchError, match=r"^engine compiled: no C compiler[^\n]*$"):
        simulate_batch(runs, 2.0, engine="compiled")


def test_a_compiler_that_fails_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: fatal error: no space left on device' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CC", str(fake))
    monkeypatch.setenv("SWARM_KERNEL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(batch_kernel, "_LOADED", {})
    with pytest.raises(BatchError, match=r"^engine compiled: cc could not build the kernel: cc: fatal"):
        simulate_batch(runs_of(config("leader.yaml")), 1.0, engine="compiled")
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half-built is left to load


def test_recording_or_substeps_keep_numpy() -> None:
    runs = runs_of(config("triangle.yaml"))
    for kwargs in ({"record": True}, {"exact_substeps": True}):
        result = simulate_batch(runs, 1.0, **kwargs)
        assert result.engine == "numpy" and "records nothing" in result.engine_note
        with pytest.raises(BatchError, match="^engine compiled: "):
            simulate_batch(runs, 1.0, engine="compiled", **kwargs)


def test_the_printed_observer_keeps_numpy() -> None:
    runs = runs_of(config("triangle.yaml", mode="paper"))
    result = simulate_batch(runs, 2.0)
    assert result.engine == "numpy" and "printed observer" in result.engine_note
    with pytest.raises(BatchError, match="printed observer"):
        simulate_batch(runs, 2.0, engine="compiled")


def test_a_swarm_of_two_kinds_or_with_varying_slip_keeps_numpy() -> None:
    """The kernel steps a swarm of one kind with constant slip; numpy steps the others (and says
    so), with the same result as engine numpy."""
    cfg = config("triangle.yaml")
    f2 = cfg.robots[2]
    assert f2.follower_gains is not None
    slower = dataclasses.replace(f2, follower_gains=dataclasses.replace(f2.follower_gains, k1=0.5))
    mixed = dataclasses.replace(cfg, robots=(*cfg.robots[:2], slower, *cfg.robots[3:]))
    for scenario, said in ((mixed, "2 different controllers"), (config("patches.yaml"), "varies")):
        runs = runs_of(scenario, 2)
        result = simulate_batch(runs, 1.0)
        assert result.engine == "numpy" and said in result.engine_note, result.engine_note
        numpy_only = simulate_batch(runs, 1.0, engine="numpy")
        np.testing.assert_array_equal(result.leader_rmse_m, numpy_only.leader_rmse_m)
        with pytest.raises(BatchError, match="the compiled kernel steps a swarm of one kind"):
            simulate_batch(runs, 1.0, engine="compiled")


def test_an_unknown_engine_is_refused() -> None:
    with pytest.raises(BatchError, match="engine must be one of auto, numpy, compiled"):
        simulate_batch(runs_of(config("leader.yaml")), 1.0, engine="gpu")


def test_auto_builds_only_where_it_pays(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """A kernel not yet built is built when numpy would take longer for the ticks than the build
    (estimated), not otherwise; once built, even a short batch uses it."""
    monkeypatch.setenv("SWARM_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(batch_kernel, "_LOADED", {})
    monkeypatch.setattr(batch_kernel, "BUILD_S_PER_NODE", 1e-4)  # triangle: ~0.17 s
    runs = runs_of(config("triangle.yaml"), 2)
    short = simulate_batch(runs, 0.5)  # ~20 steady ticks: ~0.02 s of numpy
    assert short.engine == "numpy" and "not built yet" in short.engine_note
    assert not list(tmp_path.glob("*.so"))
    long = simulate_batch(runs, 10.0)  # ~500 steady ticks: ~0.5 s of numpy
    assert long.engine == "compiled", long.engine_note
    assert len(list(tmp_path.glob("swarm_tick_*.so"))) == 1
    batch_kernel._KERNELS.clear()
    again = simulate_batch(runs, 0.5)
    assert again.engine == "compiled", again.engine_note


def test_a_guard_that_fails_keeps_numpy() -> None:
    """The kernel is traced with one substep per period; a tick with two must not run on it."""
    cfg = config("triangle.yaml")
    lay = batch.layout(cfg)
    h = 1.0 / cfg.rate_hz
    kernel = batch_kernel.kernel_for(cfg, lay, h)
    assert kernel.trace.guards
    ticks = np.zeros((3, len(batch_kernel.TICK_INPUTS)))
    ticks[:, batch_kernel.TICK_INPUTS.index("dt")] = h
    assert kernel.trace.guards_hold({"tk": ticks.T})
    ticks[1, batch_kernel.TICK_INPUTS.index("dt")] = 2.5 * h
    assert not kernel.trace.guards_hold({"tk": ticks.T})
    with pytest.raises(batch_kernel.KernelUnavailableError, match="another branch"):
        batch_kernel.run(kernel, None, None, None, None, ticks)  # type: ignore[arg-type]


# (c) the tracer: its graph is the laws' computation, its C is numpy's


def lanes(t: trace.Trace, values: np.ndarray) -> list[trace.Traced]:
    return [t.input("st", k) for k in range(values.shape[0])]


def test_traced_laws_evaluate_to_the_laws_on_arrays() -> None:
    """leader_law and follower_law (with tracking_error, unicycle_step and wrap_angle) traced
    once, evaluated on 1000 random lanes, against the same calls on arrays."""
    rng = np.random.default_rng(5)
    b = 1000
    x = np.stack([rng.uniform(-3, 3, b), rng.uniform(-3, 3, b), rng.uniform(-9, 9, b),
                  rng.uniform(-3, 3, b), rng.uniform(-3, 3, b), rng.uniform(-9, 9, b),
                  rng.uniform(-1, 1, b), rng.uniform(-2, 2, b), rng.uniform(-1, 1, b)])
    cfg = config("triangle.yaml")
    lg = next(r.leader_gains for r in cfg.robots if r.leader_gains)
    fg = next(r.follower_gains for r in cfg.robots if r.follower_gains)

    def laws(v):
        err = tracking_error(unicycle_step(stack_last(v[0], v[1], v[2]), v[6], v[7], 0.01),
                             stack_last(v[3], v[4], v[5]))
        lc = leader_law(err, v[6], v[7], v[8], lg, LeaderMode.ADAPTIVE, 0.1)
        fc = follower_law(err, v[6], v[7], fg, FollowerMode.ADAPTIVE, 0.1)
        return [lc.v_desired, lc.omega_desired, *components(lc.slip_rate), fc.v_desired,
                fc.omega_desired, *components(fc.slip_rate), wrap_angle(v[2])]

    want = laws(list(x))
    t = trace.Trace()
    outputs = [t.lift(o) for o in laws(lanes(t, x))]
    got = t.evaluate([o.index for o in outputs], {"st": x})
    assert len(got) == len(want) == 9
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        np.testing.assert_allclose(g, w, rtol=0.0, atol=1e-12, err_msg=f"output {k}")


def test_branching_on_a_lane_value_is_refused() -> None:
    t = trace.Trace()
    x = t.input("st", 0)
    with pytest.raises(trace.TraceError):
        if x > 0.0:
            pass


def test_branching_on_a_shared_value_records_a_guard() -> None:
    t = trace.Trace()
    h = t.input("tk", 0, sample=0.02)
    if h <= 0.0:
        raise AssertionError("the sample is positive")
    assert len(t.guards) == 1
    assert t.guards_hold({"tk": np.array([[0.02, 0.5]])})
    assert not t.guards_hold({"tk": np.array([[0.02, -1.0]])})


SPECIAL = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 3.0, -3.5, 7.0, -7.0, 1e-300, 1e300, np.pi, -np.pi,
                    2 * np.pi, np.inf, -np.inf, np.nan])


def compiled_outputs(t: trace.Trace, outputs: list[trace.Sym], inputs: np.ndarray) -> np.ndarray:
    """Outputs of a trace computed by its compiled C, one lane per column of ``inputs``."""
    slots = max(inputs.shape[0], len(outputs))
    st = np.zeros((slots, inputs.shape[1]))
    st[:inputs.shape[0]] = inputs
    source = batch_kernel.c_source(t, [("st", k, o.index) for k, o in enumerate(outputs)])
    out = batch_kernel.call(batch_kernel.build(source), st, np.zeros((1, st.shape[1])), np.zeros((1, 1)))
    return out[:len(outputs)]


def bits(a: np.ndarray) -> np.ndarray:
    """The bit patterns of float64 values (so that -0.0 is not 0.0), every NaN as one."""
    a = np.where(np.isnan(a), np.nan, a)
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def test_compiled_c_is_numpy_on_special_values() -> None:
    """max/min/clip propagate NaN, sign keeps it, mod takes the divisor's sign, where selects:
    bit for bit as numpy's float64 loops (signed zeros included), on zeros, infinities and NaN
    in every pairing."""
    a, b = (g.ravel() for g in np.meshgrid(SPECIAL, SPECIAL))
    values = np.stack([a, b])
    t = trace.Trace()
    x, y = lanes(t, values)
    exprs = [x + y, x - y, x * y, x / y, -x, abs(x), np.maximum(x, y), np.minimum(x, y),
             np.clip(x, -1.0, 2.0), np.sign(x), np.mod(x, 2.0 * np.pi), np.where(x > y, x, y),
             np.where((x >= 0.0) & (y < 1.0), 1.0, 0.0), np.sqrt(x), np.floor(x), wrap_angle(x),
             np.clip(x, 0.0, 1.0), np.clip(x, -0.0, 0.0), np.clip(x, np.nan, 1.0), np.maximum(y, x)]
    outputs = [t.lift(e) for e in exprs]
    with np.errstate(all="ignore"):
        want = t.evaluate([o.index for o in outputs], {"st": values})
        direct = {0: a + b, 6: np.maximum(a, b), 7: np.minimum(a, b), 8: np.clip(a, -1.0, 2.0),
                  15: wrap_angle(a), 16: np.clip(a, 0.0, 1.0), 17: np.clip(a, -0.0, 0.0),
                  18: np.clip(a, np.nan, 1.0), 19: np.maximum(b, a)}
    for k, d in direct.items():  # the graph is what numpy computes
        np.testing.assert_array_equal(bits(want[k]), bits(d), err_msg=f"expression {k}")
    got = compiled_outputs(t, outputs, values)
    exact = np.abs(a) < 4 * np.pi  # the C mod is a - b floor(a / b): numpy's where |a / b| < 2
    for k, w in enumerate(want):
        w = np.broadcast_to(w, got[k].shape)
        where = exact if k in (10, 15) else slice(None)
        np.testing.assert_array_equal(bits(got[k][where]), bits(w[where]), err_msg=f"expression {k}")


def test_truth_values_in_arithmetic_are_refused() -> None:
    """C adds truth values as 0/1 (True + True = 2) where numpy gives True or refuses."""
    t = trace.Trace()
    x = t.input("st", 0)
    with pytest.raises(trace.TraceError, match="truth value"):
        _ = (x > 0.0) + (x < 1.0)
    with pytest.raises(trace.TraceError, match="truth value"):
        _ = x & (x > 0.0)


def test_compiled_elementary_functions_are_within_a_few_ulp() -> None:
    rng = np.random.default_rng(2)
    values = np.stack([rng.uniform(-50, 50, 4096), rng.uniform(-5, 5, 4096)])
    t = trace.Trace()
    x, y = lanes(t, values)
    exprs = [np.sin(x), np.cos(x), np.exp(y), np.arctan2(x, y), np.hypot(x, y), np.tanh(y)]
    outputs = [t.lift(e) for e in exprs]
    want = t.evaluate([o.index for o in outputs], {"st": values})
    got = compiled_outputs(t, outputs, values)
    for k, w in enumerate(want):
        ulp = np.abs(got[k] - w) / np.spacing(np.maximum(np.abs(w), 1e-300))
        assert np.max(ulp) <= 4, f"expression {k}: {np.max(ulp)} ulp"


# (d) the CLI: swarm tables --fast --engine, swarm bench batch --engine


@pytest.mark.graph
def test_fast_tables_name_the_engine_and_agree_across_engines(tmp_path, domain_id: int) -> None:
    texts = {}
    for engine in ("numpy", "compiled"):
        proc = swarm("tables", "--fast", "--duration", "12", "--engine", engine, "--out",
                     str(tmp_path / engine), domain=domain_id, timeout=300)
        assert proc.returncode == 0, proc.stderr
        texts[engine] = proc.stdout
    assert "formation_core/batch.py, numpy, no ROS" in texts["numpy"]
    assert re.search(r"formation_core/batch.py, numpy to tick \d+, then its compiled kernel, no ROS",
                     texts["compiled"])
    numbers = {e: re.findall(r"\| (\d+\.\d+) ", t) for e, t in texts.items()}
    assert len(numbers["numpy"]) >= 12 and numbers["numpy"] == numbers["compiled"]


@pytest.mark.graph
def test_engine_flags_are_checked_in_one_line(domain_id: int) -> None:
    proc = swarm("tables", "--engine", "numpy", domain=domain_id, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "swarm: error: --runs, --seed and --engine need --fast"
    proc = swarm("tables", "--fast", "--engine", "gpu", domain=domain_id, timeout=60)
    assert proc.returncode == 2 and "invalid choice: 'gpu'" in proc.stderr


def test_a_damaged_cached_kernel_is_built_again(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """A library cut short (a crash while copying the cache, a full disk) is replaced, not fatal."""
    monkeypatch.setenv("SWARM_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(batch_kernel, "_LOADED", {})
    cfg = config("leader.yaml")
    lay = batch.layout(cfg)
    _, library = batch_kernel._library(batch_kernel.source_for(cfg, lay, 1.0 / cfg.rate_hz).text)
    library.write_bytes(b"\x7fELF" + bytes(96))  # where the kernel will be looked for
    runs = runs_of(cfg, 3)
    got = simulate_batch(runs, 2.0, engine="compiled")
    assert got.engine == "compiled"
    assert library.stat().st_size > 1000
    assert_same_results(got, simulate_batch(runs, 2.0, engine="numpy"), ENGINE_ATOL, ENGINE_RTOL)


def test_an_unwritable_kernel_cache_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("SWARM_KERNEL_CACHE", str(blocker / "kernels"))
    monkeypatch.setattr(batch_kernel, "_LOADED", {})
    runs = runs_of(config("leader.yaml"))
    with pytest.raises(BatchError, match=r"^engine compiled: kernel cache .*kernels: Not a directory$"):
        simulate_batch(runs, 1.0, engine="compiled")
    monkeypatch.setattr(batch_kernel, "BUILD_S_PER_NODE", 0.0)  # auto would build: it falls back
    result = simulate_batch(runs, 1.0)
    assert result.engine == "numpy" and result.engine_note.startswith("kernel cache ")


def test_a_law_the_tracer_cannot_take_keeps_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """A law changed to do something the tracer does not take (here: ``np.cbrt``, a ufunc it
    has no C for) falls back to numpy in auto mode and is one line in compiled mode, not a
    traceback."""
    original = formation_metrics.position_error

    def position_error(a, b):
        return np.cbrt(original(a, b))

    monkeypatch.setattr(formation_metrics, "position_error", position_error)
    runs = runs_of(config("leader.yaml"))
    with pytest.raises(BatchError, match=r"^engine compiled: the laws could not be traced: [^\n]+$"):
        simulate_batch(runs, 1.0, engine="compiled")
    auto = simulate_batch(runs, 1.0)
    assert auto.engine == "numpy" and auto.engine_note.startswith("the laws could not be traced: ")


# (e) the laws do not know the engine


def test_the_laws_import_nothing_of_the_engine() -> None:
    """No module of formation_core imports batch_engine, at module level or in a function: the
    tracer follows the laws through numpy's own dispatch, and the batch core steps numpy only."""
    for path in sorted(Path(formation_core.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not [n for n in names if n.split(".")[0] == "batch_engine"], f"{path.name}: {names}"


def test_a_traced_array_goes_through_the_laws_as_a_batch_of_one() -> None:
    """The laws' array helpers keep a traced array traced (type and shape), through numpy's
    dispatch: coercion, components, stacking, wrapping in place, reductions, clipping."""
    t = trace.Trace()
    x, y, th = (t.input("st", k) for k in range(3))
    pose = stack_last(x, y, th)
    assert isinstance(pose, trace.Traced) and pose.shape == (1, 3)
    assert all(isinstance(c, trace.Traced) and c.shape == (1,) for c in components(pose))
    for value in (wrap_angle(th), np.sum(pose * pose, axis=-1), np.max(np.abs(pose), axis=-1),
                  np.clip(x, 0.0, 1.0), np.sinc(x), x ** 2):
        assert isinstance(value, trace.Traced) and value.shape == (1,)
    assert bool((x > 0.0).any()) and not bool((x > 0.0).all())  # undecided: every case computed
    with pytest.raises(trace.TraceError, match="over the runs"):
        np.sum(x)
