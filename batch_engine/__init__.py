"""The batch core's compiled engine, a floor above the laws: it imports :mod:`formation_core`,
which knows nothing of it.

- :mod:`batch_engine.trace`: traced arrays, which run the laws' numpy code on symbols through
  numpy's own dispatch (``__array_ufunc__``, ``__array_function__``) and record its graph;
- :mod:`batch_engine.kernel`: one steady tick of a scenario traced, emitted as C, built with the
  system's compiler (kept in a cache on disk) and run through ctypes on the batch's state;
- :mod:`batch_engine.simulate`: :func:`simulate_batch`, the numpy batch of
  :mod:`formation_core.batch` with the engine of its steady ticks chosen per call
  (``engine="auto" | "numpy" | "compiled"``).

See docs/batch.md.
"""
from batch_engine.simulate import ENGINES, EngineResult, simulate_batch

__all__ = ["ENGINES", "EngineResult", "simulate_batch"]
