"""Real-time scheduling (swarm_ros/realtime.py, ``swarm run --realtime``, ``swarm bench scale
--realtime``): every process and thread of a run under SCHED_FIFO, or one line saying why not."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, children, swarm

from swarm_ros import dds, realtime

WHY_NOT = realtime.available()
needs_realtime = pytest.mark.skipif(WHY_NOT is not None, reason=f"no real-time scheduling here: {WHY_NOT}")


@pytest.mark.parametrize("priority", [0, -3, 100])
def test_a_priority_out_of_range_is_refused(priority: int) -> None:
    with pytest.raises(realtime.RealtimeError, match=r"^real-time priority must be in 1\.\.99, got "):
        realtime.enter(priority)
    assert realtime.policy() == ("SCHED_OTHER", 0)


def test_not_permitted_says_what_it_needs(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(realtime.RealtimeError) as caught:
        realtime.enter(10)
    message = str(caught.value)
    assert "\n" not in message
    assert "CAP_SYS_NICE" in message and "rtprio limit >= 10" in message and "ulimit -r is " in message


@pytest.mark.graph
def test_swarm_run_refuses_a_bad_priority_in_one_line(domain_id: int) -> None:
    proc = swarm("run", "triangle.yaml", "--realtime", "100", "--duration", "1", domain=domain_id,
                 timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "swarm: error: --realtime: real-time priority must be in 1..99, got 100"


def _thread_policies(pid: int) -> list[tuple[str, int]]:
    policies = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            policies.append(realtime.policy(int(task.name)))
        except OSError:  # a thread that just ended
            continue
    return policies


@pytest.mark.realtime  # real-time scheduling of free-running runs: make test-realtime
@pytest.mark.graph
@needs_realtime
def test_every_thread_of_every_host_runs_under_sched_fifo(tmp_path: Path, domain_id: int) -> None:
    cmd = [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--duration", "8",
           "--realtime", "7", "--robots-per-process", "2", "--json", "--out", str(tmp_path),
           "--name", "rt"]
    proc = subprocess.Popen(cmd, env=dds.environment(domain_id), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    seen: dict[int, list[tuple[str, int]]] = {}
    try:
        deadline = time.monotonic() + 60
        while len(seen) < 2 and time.monotonic() < deadline and proc.poll() is None:
            for child in children(proc.pid):  # the host processes, once their DDS is up
                policies = _thread_policies(child)
                if len(policies) >= 5:
                    seen[child] = policies
            time.sleep(0.2)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert "real-time scheduling, SCHED_FIFO 7, for every process of the run" in err
    assert len(seen) == 2, f"host processes seen: {seen}"  # 4 robots, 2 per process
    for child, policies in seen.items():
        assert set(policies) == {("SCHED_FIFO", 7)}, (child, policies)
    assert json.loads(out)["formation_rmse_m"] < 1.0  # the swarm ran as ever


@pytest.mark.realtime  # real-time scheduling of free-running runs: make test-realtime
@pytest.mark.graph
@needs_realtime
def test_bench_scale_smoke_under_sched_fifo(domain_id: int) -> None:
    proc = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "scale", "--smoke",
                           "--realtime", "--json", "--quiet", "--domain-id", str(domain_id)],
                          env=dds.environment(domain_id), cwd=REPO, capture_output=True, text=True,
                          timeout=150)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = json.loads(proc.stdout)["results"]
    assert row["error"] == "" and row["realtime"] == realtime.DEFAULT_PRIORITY
    cpus = os.cpu_count() or 1
    assert row["host_processes"] == min(row["robots"], cpus)  # one host process per CPU
    assert 0.0 < row["rtf"] <= 1.2 and 0.0 < row["latency_p50_ms"] <= row["latency_p99_ms"]


@pytest.mark.realtime  # real-time scheduling of free-running runs: make test-realtime
@pytest.mark.graph
@needs_realtime
def test_bench_lockstep_runs_its_runs_with_realtime(domain_id: int) -> None:
    def bench(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "lockstep",
                               "--smoke", "--domain-id", str(domain_id), *args],
                              env=dds.environment(domain_id), cwd=REPO, capture_output=True,
                              text=True, timeout=120)

    done = bench("--realtime", "5")
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("swarm run --realtime 5 (SCHED_FIFO)\n")
    refused = bench("--realtime", "100")  # the flag reaches the run, which refuses it
    assert refused.returncode == 1
    assert "real-time priority must be in 1..99, got 100" in refused.stderr
