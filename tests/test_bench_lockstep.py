"""``swarm bench lockstep``: the smoke run through the real graph (CI runs it so that the
benchmark cannot rot), a failing run reported in one line, and the verdict's arithmetic."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bringup_scripts.bench.lockstep import LockstepRun, table
from swarm_ros import dds

REPO = Path(__file__).resolve().parents[1]


def _bench(*args: str, domain: int) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "lockstep",
                           *args, "--domain-id", str(domain)],
                          env=dds.environment(domain), cwd=REPO, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.graph
def test_smoke_run_prints_plausible_figures(domain_id: int) -> None:
    done = _bench("--smoke", "--json", domain=domain_id)
    assert done.returncode == 0, done.stderr
    (run,) = json.loads(done.stdout)
    assert run["topology"] == "triangle.yaml" and run["simulated_s"] == 2.0
    # 2 s at 50 Hz: odometry, commands and telemetry of 4 robots, about 32 messages a tick
    assert 20 * 100 < run["messages"] < 40 * 102
    # the run's own time is part of the time to the closed bag, which is part of the wall time
    assert 0.0 < run["run_s"] <= run["bag_s"] + 0.05 and run["bag_s"] < run["wall_s"]
    assert run["cpu_s"] > 0.5  # a supervisor and a host process did the work, not this one


@pytest.mark.graph
def test_a_failing_run_is_one_line(domain_id: int) -> None:
    done = _bench("no_such_topology.yaml", "--smoke", domain=domain_id)
    assert done.returncode == 1
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("swarm: error: no_such_topology.yaml: "), lines
    assert "Traceback" not in done.stderr


def test_the_verdict_is_the_best_wall_time_against_the_target() -> None:
    def run(wall: float, bag: float) -> LockstepRun:
        return LockstepRun("triangle.yaml", 60.0, wall, bag, bag - 1.0, 2 * wall, 96020, 1.0)

    slow = table([run(9.5, 8.9), run(10.5, 9.9), run(12.0, 11.4)], 6.0).splitlines()
    assert slow[-2] == ("wall time (whole command): best 9.50 s, median 10.50 s for 60 s "
                        "simulated (6.3x real time); target <= 6 s: not met")
    assert slow[-1].startswith("to the bag closed: best 8.90 s, median 9.90 s")
    split = table([run(7.0, 6.4), run(6.5, 5.9)], 6.0).splitlines()
    assert split[-2].endswith("not met") and split[-1].endswith("target <= 6 s: met")
    assert "target" not in table([run(7.0, 6.4)], None)
