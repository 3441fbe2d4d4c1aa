"""Golden bags: short lockstep runs kept in ``bags/golden/``, analysed by CI on every run.

A lockstep run is reproducible on a given machine, and to within rounding across machines (the
last bits of sin, cos and sums differ between CPUs and numpy builds): re-running a golden
scenario and comparing it with its bag, within explicit tolerances, catches any change that
alters results (a law, a gain, the timing of a node); comparing ``swarm report`` of the bag with
the stored metrics catches a change in the metrics themselves. Both stored and fresh metrics are
also held to the README's promises (:data:`PROMISES`), so that a refresh cannot bless a broken
law. When a change is meant to alter results, refresh on purpose:

    make golden            # = swarm golden --refresh; then review and commit bags/golden/
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ros import dds

GOLDEN_DIR = Path(__file__).resolve().parents[2] / "bags" / "golden"
# 20 s: long enough for the promises below (slip within 2 % by 20 s, formation after 10 s)
SCENARIOS = {"leader": ("leader.yaml", 20.0), "triangle": ("triangle.yaml", 20.0)}
# series of a fresh run against its golden bag: |a - b| <= SERIES_ATOL + SERIES_RTOL |a|
# (lockstep runs on two CPUs drift apart by rounding: 1e-11 m seen over 10 s of the triangle)
SERIES_RTOL, SERIES_ATOL = 1e-9, 1e-9
# stored metrics against the report of the same bag: only the report's own rounding differs
METRIC_RTOL, METRIC_ATOL = 1e-9, 1e-12


class GoldenError(RuntimeError):
    """A golden run that breaks a promise, or that could not be recorded; one line."""


# What the README promises of the shipped scenarios, checked on every golden bag (stored and
# fresh): (metric path, bound, what it means). A path is a tuple of keys into `swarm report
# --json`; "*" is every follower of the run.
BOUND_M = 0.05
PROMISES: dict[str, list[tuple[tuple[str, ...], float, str]]] = {
    "leader": [
        (("leader_rmse_m",), BOUND_M, "leader tracking RMSE <= 5 cm"),
        (("slip_settling_time_s", "leader"), 20.0, "leader slip estimate within 2 % by 20 s"),
    ],
    "triangle": [
        (("leader_rmse_m",), BOUND_M, "leader tracking RMSE <= 5 cm"),
        (("follower_rmse_after_10s_m", "*"), BOUND_M, "formation within 5 cm after 10 s"),
        (("slip_settling_time_s", "*"), 20.0, "follower slip estimate within 2 % by 20 s"),
        (("observer_error", "*", "position_m_rms_after_2s"), 0.03,
         "observer position error within 0.03 m after 2 s"),
        (("observer_error", "*", "v_m_s_rms_after_2s"), 0.03,
         "observer speed error within 0.03 m/s after 2 s"),
        (("observer_error", "*", "omega_rad_s_rms_after_2s"), 0.03,
         "observer rate error within 0.03 rad/s after 2 s"),
    ],
}

COMPARED_SUFFIXES = ("/odom", "/leader_estimate", "/slip_estimate", "/reference",
                     "/formation_offset", "/tracking_error", "/formation_error")


def record(name: str, out_dir: Path, domain_id: int | None = None) -> Path:
    """Run golden scenario ``name`` in lockstep into ``out_dir/name``."""
    topology, duration = SCENARIOS[name]
    target = out_dir / name
    if target.exists():
        shutil.rmtree(target)
    shutil.rmtree(out_dir / f"{name}.logs", ignore_errors=True)
    proc = subprocess.run(
        [sys.executable, "-m", "bringup_scripts.cli", "run", topology, "--duration", str(duration),
         "--lockstep", "--out", str(out_dir), "--name", name, "--quiet", "--json"],
        env=dds.environment(domain_id), capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise GoldenError(f"golden {name}: {(proc.stderr.strip().splitlines() or ['no output'])[-1]}")
    shutil.rmtree(out_dir / f"{name}.logs", ignore_errors=True)
    return target


def _values(metrics: Any, path: tuple[str, ...], followers: list[str],
            where: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted path, value) of every metric ``path`` names ("*": each of ``followers``)."""
    if not path:
        yield where, metrics
        return
    key, rest = path[0], path[1:]
    for k in followers if key == "*" else [key]:
        value = metrics.get(k) if isinstance(metrics, dict) else None
        yield from _values(value, rest, followers, f"{where}.{k}" if where else k)


def broken_promises(name: str, metrics: dict[str, Any]) -> list[str]:
    """The README's promises (:data:`PROMISES`) that ``metrics`` of golden scenario ``name``
    break (a missing or unsettled value breaks its promise); empty: every one is kept."""
    out = []
    followers = list(metrics.get("followers") or [])
    for path, bound, meaning in PROMISES[name]:
        if "*" in path and not followers:
            out.append(f"{name}: no followers in the run ({meaning})")
        for where, value in _values(metrics, path, followers):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value > bound:
                out.append(f"{name}: {where} = {value} breaks '{meaning}' (bound {bound:g})")
    return out


def refresh(domain_id: int | None = None) -> list[Path]:
    """Re-record every golden bag and its metrics (``bags/golden/<name>.json``); a run that
    breaks a promise is refused (GoldenError) and nothing of it is written."""
    from bringup_scripts.report.metrics import compute, to_json

    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        fresh = {}
        for name in SCENARIOS:
            bag = record(name, Path(tmp), domain_id)
            metrics = compute(bag)
            broken = broken_promises(name, metrics)
            if broken:
                raise GoldenError("refusing to refresh the golden bags: " + "; ".join(broken))
            metrics["bag"] = f"bags/golden/{name}"
            fresh[name] = (bag, metrics)
        for name, (bag, metrics) in fresh.items():
            shutil.rmtree(GOLDEN_DIR / name, ignore_errors=True)
            shutil.copytree(bag, GOLDEN_DIR / name)
            (GOLDEN_DIR / f"{name}.json").write_text(to_json(metrics) + "\n")
            written += [GOLDEN_DIR / name, GOLDEN_DIR / f"{name}.json"]
    return written


def metric_differences(stored: Any, now: Any, where: str = "",
                       rtol: float = METRIC_RTOL, atol: float = METRIC_ATOL) -> list[str]:
    """Where two ``swarm report --json`` results differ: numbers beyond
    ``atol + rtol * |stored|``, anything else when not equal; empty: the same metrics."""
    if isinstance(stored, dict) and isinstance(now, dict):
        out = [f"{where}.{k}: only stored" for k in sorted(set(stored) - set(now))]
        out += [f"{where}.{k}: only now" for k in sorted(set(now) - set(stored))]
        for k in sorted(set(stored) & set(now)):
            out += metric_differences(stored[k], now[k], f"{where}.{k}", rtol, atol)
        return out
    if isinstance(stored, list) and isinstance(now, list) and len(stored) == len(now):
        return [d for i, (a, b) in enumerate(zip(stored, now, strict=True))
                for d in metric_differences(a, b, f"{where}[{i}]", rtol, atol)]
    numbers = (int, float)
    if isinstance(stored, numbers) and isinstance(now, numbers) \
            and not isinstance(stored, bool) and not isinstance(now, bool):
        if math.isclose(now, stored, rel_tol=rtol, abs_tol=atol) or (
                math.isnan(stored) and math.isnan(now)):
            return []
        return [f"{where}: {stored!r} stored, {now!r} now"]
    return [] if stored == now else [f"{where}: {stored!r} stored, {now!r} now"]


def compared_series(bag: Path) -> dict[str, np.ndarray]:
    """The deterministic numeric content of a bag (stamps and values of the robots' topics)."""
    from bringup_scripts.report.metrics import load_series

    return {t: s for t, s in load_series(bag).items() if t.endswith(COMPARED_SUFFIXES)}


def differences(golden: Path, fresh: Path, rtol: float = SERIES_RTOL,
                atol: float = SERIES_ATOL, until_s: float | None = None) -> list[str]:
    """Where a fresh run departs from its golden bag by more than ``atol + rtol * |golden|``
    (empty: the same run, to within rounding); with ``until_s``, only their first ``until_s``
    seconds (a shorter fresh run)."""
    a, b = compared_series(golden), compared_series(fresh)
    if until_s is not None:
        a, b = ({t: s[s[:, 0] <= until_s] for t, s in series.items()} for series in (a, b))
    out = [f"{t}: only in the golden bag" for t in sorted(set(a) - set(b))]
    out += [f"{t}: only in the fresh run" for t in sorted(set(b) - set(a))]
    for topic in sorted(set(a) & set(b)):
        x, y = a[topic], b[topic]
        if x.shape != y.shape:
            out.append(f"{topic}: {len(x)} messages in the golden bag, {len(y)} now")
            continue
        gap = np.abs(x - y)
        excess = gap - (atol + rtol * np.abs(x))
        if np.nanmax(excess) > 0 or not np.array_equal(np.isnan(x), np.isnan(y)):
            row = int(np.nanargmax(excess.max(axis=1)))
            out.append(f"{topic}: differs by {np.nanmax(gap):.3g} first near t = {x[row, 0]:.2f} s")
    return out


def main_compare(a: str, b: str) -> int:
    diffs = differences(Path(a), Path(b))
    print("\n".join(diffs) if diffs else "identical")
    return 1 if diffs else 0


def dump(result: dict) -> str:
    return json.dumps(result, indent=2, sort_keys=True)
