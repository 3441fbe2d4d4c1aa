"""The batch core with an engine: numpy for every tick, or the compiled kernel from the first
steady tick on (:mod:`batch_engine.kernel`), chosen per call.

:func:`simulate_batch` is :func:`formation_core.batch.simulate_batch` with one more argument,
``engine``: it steps the same :class:`~formation_core.batch.BatchStepper` with numpy until every
tick is the same operations, then hands the stepper's state to the kernel for every remaining
tick, and reads the result from the stepper as numpy would have left it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from batch_engine import kernel
from formation_core.batch import (
    LATE_START_S,
    BatchError,
    BatchResult,
    BatchRuns,
    BatchStepper,
)

ENGINES = ("auto", "numpy", "compiled")


@dataclass
class EngineResult(BatchResult):
    """A :class:`~formation_core.batch.BatchResult` and what stepped it."""

    engine: str = "numpy"  # what stepped the steady ticks: "numpy" or "compiled"
    compiled_from_tick: int | None = None  # the first tick the compiled kernel stepped
    engine_note: str = ""  # why the compiled kernel did not run, if it was asked for


def simulate_batch(runs: BatchRuns, duration_s: float, record: bool = False,
                   exact_substeps: bool = False, late_start_s: float = LATE_START_S,
                   engine: str = "auto") -> EngineResult:
    """:func:`formation_core.batch.simulate_batch` (the same arguments and results), with the
    steady ticks stepped by ``engine``.

    ``engine``: ``numpy`` steps every tick with numpy; ``compiled`` steps the steady ticks (from
    the first at which every observer runs and every follower has commanded) with the compiled
    kernel of :mod:`batch_engine.kernel` (building it first if it is not in the kernel cache)
    and raises :class:`~formation_core.batch.BatchError` if it cannot; ``auto`` (the default)
    does so where it can and where it pays (not with ``record``, ``exact_substeps`` or the
    printed observer, nor without a C compiler, nor when building the kernel would take longer
    than numpy takes for the ticks) and keeps numpy otherwise, saying why in
    :attr:`EngineResult.engine_note`.
    """
    if engine not in ENGINES:
        raise BatchError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    stepper = BatchStepper(runs, duration_s, record, exact_substeps, late_start_s)
    config, lay, h, n = runs.config, stepper.layout, stepper.period_s, stepper.ticks
    note = ""
    compiled = engine != "numpy"
    if compiled and (record or exact_substeps):
        note = "the compiled kernel records nothing and integrates one arc per period"
        compiled = False
    if engine == "compiled" and not compiled:
        raise BatchError(f"engine compiled: {note}")
    first_compiled = None
    for k in range(n):
        if compiled and stepper.steady(k):
            try:
                budget = (None if engine == "compiled" else
                          kernel.numpy_seconds(runs.runs, len(lay.followers) + 1, n - k))
                built = kernel.kernel_for(config, lay, k * h - (k - 1) * h, budget)
                ticks = kernel.tick_inputs(stepper, k, n - k)
                kernel.run(built, stepper.state, stepper.metrics, stepper.slip, runs.adaptive, ticks)
                first_compiled = k
                break
            except kernel.KernelUnavailableError as error:
                if engine == "compiled":
                    raise BatchError(f"engine compiled: {error}") from None
                note, compiled = str(error), False
        stepper.step(k)
    result = stepper.result()
    return EngineResult(**{f.name: getattr(result, f.name) for f in dataclasses.fields(result)},
                        engine="numpy" if first_compiled is None else "compiled",
                        compiled_from_tick=first_compiled, engine_note=note)
