"""``swarm bench lockstep --profile`` (swarm_ros/profile.py, bringup_scripts/bench/profile.py):
each span counts its own time only, the table adds the processes up per tick, and a profiled
smoke run names every part of a tick. Nothing here asserts a duration."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bringup_scripts.bench.profile import table
from swarm_ros import dds
from swarm_ros.profile import Profile, kind_of

REPO = Path(__file__).resolve().parents[1]


def test_a_span_counts_its_own_time_not_that_of_the_timed_calls_inside() -> None:
    profile = Profile("host")
    ticks: list[int] = []

    def inner() -> None:
        ticks.append(1)

    timed_inner = profile.wrap(inner, ("message", "odom", "publish"))

    def outer() -> None:
        for _ in range(3):
            timed_inner()

    profile.wrap(outer, ("node", "sim_robot", "tick"))()
    inner_calls, inner_ns = profile.spans[("message", "odom", "publish")]
    outer_calls, outer_ns = profile.spans[("node", "sim_robot", "tick")]
    assert (inner_calls, outer_calls, len(ticks)) == (3, 1, 3)
    assert inner_ns >= 0 and outer_ns >= 0
    profile.begin()  # the first tick: what came before is start-up
    assert profile.spans[("message", "odom", "publish")] == [0, 0]


def test_a_message_kind_is_its_topic_without_the_robot() -> None:
    assert [kind_of(t) for t in ("/f1/odom", "/tf", "/leader/slip_estimate")] == [
        "odom", "tf", "slip_estimate"]


def test_the_table_adds_the_processes_up_per_tick() -> None:
    processes = [
        {"role": "host", "pid": 1, "cpu_ns": 10_000_000, "main_thread_ns": 8_000_000,
         "spans": [["message", "odom", "publish", 100, 2_000_000],
                   ["node", "sim_robot", "tick", 100, 4_000_000]]},
        {"role": "host", "pid": 2, "cpu_ns": 10_000_000, "main_thread_ns": 8_000_000,
         "spans": [["message", "odom", "publish", 100, 2_000_000]]},
        {"role": "supervisor", "pid": 3, "cpu_ns": 5_000_000, "main_thread_ns": 4_000_000,
         "spans": [["supervisor", "barrier", "answered", 100, 1_000_000]]},
    ]
    text = table(processes, ticks=100, messages=400)
    assert "| message | odom | publish | 2.0 | 20.0 | 40.0 | 16.0 % |" in text
    assert "| message | **all kinds** | publish | 2.0 | 20.0 | 40.0 | 16.0 % |" in text
    # the hosts' main threads: 160 us a tick, of which 80 in spans
    assert "| python | host | main thread outside every span" in text
    assert "| total | host | CPU of 2 process(es) | 0.0 | - | 200.0 | 80.0 % |" in text
    assert "4.0 a tick" in text


@pytest.mark.graph
def test_a_profiled_smoke_run_names_every_part_of_a_tick(domain_id: int) -> None:
    done = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "lockstep",
                           "--profile", "--duration", "1", "--domain-id", str(domain_id)],
                          env=dds.environment(domain_id), cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    out = done.stdout
    assert "profile of run 1: 2 processes, 51 ticks" in out
    for row in ("| message | odometry | build", "| message | **all kinds** | publish",
                "| message | odom | links + tap", "| node | follower_node |",
                "| node | observer_node |", "| node | sim_robot | tick",
                "| loop | reader gate | refresh", "| supervisor | barrier | heard",
                "| supervisor | recorder | tapped batch", "| total | supervisor |"):
        assert row in out, f"no row {row!r} in the profile"
