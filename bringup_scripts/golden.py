"""Golden bags: short lockstep runs kept in ``bags/golden/``, analysed by CI on every run.

A lockstep run is reproducible to the last bit on a given machine, so re-running a golden
scenario and comparing it with its bag catches any change that alters results (a law, a gain,
the timing of a node); comparing ``swarm report`` of the bag with the stored metrics catches a
change in the metrics themselves. When a change is meant to alter results, refresh on purpose:

    make golden            # = swarm golden --refresh; then review and commit bags/golden/
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from swarm_ros import dds

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "bags" / "golden"
SCENARIOS = {"leader": ("leader.yaml", 10.0), "triangle": ("triangle.yaml", 10.0)}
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
        raise RuntimeError(f"golden {name}: {proc.stderr.strip().splitlines()[-1:]}")
    shutil.rmtree(out_dir / f"{name}.logs", ignore_errors=True)
    return target


def refresh(domain_id: int | None = None) -> list[Path]:
    """Re-record every golden bag and its metrics (``bags/golden/<name>.json``)."""
    from bringup_scripts.report import compute, to_json

    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    written = []
    for name in SCENARIOS:
        bag = record(name, GOLDEN_DIR, domain_id)
        metrics = compute(bag)
        metrics["bag"] = f"bags/golden/{name}"
        (GOLDEN_DIR / f"{name}.json").write_text(to_json(metrics) + "\n")
        written += [bag, GOLDEN_DIR / f"{name}.json"]
    return written


def compared_series(bag: Path) -> dict[str, np.ndarray]:
    """The deterministic numeric content of a bag (stamps and values of the robots' topics)."""
    from bringup_scripts.report import load_series

    return {t: s for t, s in load_series(bag).items() if t.endswith(COMPARED_SUFFIXES)}


def differences(golden: Path, fresh: Path, atol: float = 1e-9) -> list[str]:
    """Where a fresh run departs from its golden bag (empty: identical within ``atol``)."""
    a, b = compared_series(golden), compared_series(fresh)
    out = [f"{t}: only in the golden bag" for t in sorted(set(a) - set(b))]
    out += [f"{t}: only in the fresh run" for t in sorted(set(b) - set(a))]
    for topic in sorted(set(a) & set(b)):
        x, y = a[topic], b[topic]
        if x.shape != y.shape:
            out.append(f"{topic}: {len(x)} messages in the golden bag, {len(y)} now")
            continue
        gap = np.abs(x - y)
        if np.nanmax(gap) > atol:
            row = int(np.nanargmax(gap.max(axis=1)))
            out.append(f"{topic}: differs by {np.nanmax(gap):.3g} first near t = {x[row, 0]:.2f} s")
    return out


def main_compare(a: str, b: str) -> int:
    diffs = differences(Path(a), Path(b))
    print("\n".join(diffs) if diffs else "identical")
    return 1 if diffs else 0


def dump(result: dict) -> str:
    return json.dumps(result, indent=2, sort_keys=True)
