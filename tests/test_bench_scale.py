"""``swarm bench scale``: the generated topologies, the figures' arithmetic, and the smoke run
through the real graph (which is what CI runs so that the benchmark cannot rot)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import deque
from pathlib import Path

import pytest

from bringup_scripts.bench import probe
from bringup_scripts.bench import scale as bench_scale
from bringup_scripts.bringup import topology_file
from bringup_scripts.bringup.topology_parser import parse_topology
from swarm_ros import dds, params

REPO = Path(__file__).resolve().parents[1]
SIZES = range(4, 65)
DEFAULTS = {kind: params.node_defaults(node) for kind, node in topology_file.NODE_KINDS.items()}


def _reachable(edges: list[str], source: str) -> set[str]:
    """Robots with a directed path from ``source`` (``a -> b``: b hears a; ``a -- b``: both)."""
    out: dict[str, set[str]] = {}
    for edge in edges:
        if "--" in edge:
            a, b = (s.strip() for s in edge.split("--"))
            out.setdefault(a, set()).add(b)
            out.setdefault(b, set()).add(a)
        else:
            a, b = (s.strip() for s in edge.split("->"))
            out.setdefault(a, set()).add(b)
    seen, todo = {source}, deque([source])
    while todo:
        for nxt in out.get(todo.popleft(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


@pytest.mark.parametrize("graph", bench_scale.GRAPHS)
def test_generated_topologies_are_valid(graph: str, tmp_path: Path) -> None:
    for n in SIZES:
        data = bench_scale.topology_data(graph, n)
        names = [r["name"] for r in data["robots"]]
        assert len(names) == n and len(set(names)) == n, (graph, n)
        assert [r["role"] for r in data["robots"]].count("leader") == 1
        assert _reachable(data["edges"], "leader") == set(names), (graph, n)
        slots = [(0.0, 0.0)] + [tuple(r["offset"]) for r in data["robots"][1:]]
        closest = min(math.dist(a, b) for i, a in enumerate(slots) for b in slots[i + 1:])
        assert closest >= bench_scale.SPACING_M - 1e-9, (graph, n, closest)
        for robot in data["robots"][1:]:  # every follower starts in its slot
            assert robot["initial_pose"][:2] == robot["offset"]
        # and the project's own validation (types, edges, a path from the leader) accepts it
        topology = parse_topology(data, f"{graph}{n}", DEFAULTS,
                                  set_by_topology=params.SET_BY_TOPOLOGY)
        assert len(topology.robots) == n
        if n in (4, 64):  # the file as written, read back as `swarm run` reads it
            path = bench_scale.write_topology(graph, n, tmp_path)
            assert topology_file.load(path).edges == topology.edges
        k = bench_scale.auto_robots_per_process(n)
        assert math.ceil(n / k) <= bench_scale.auto_processes() <= bench_scale.MAX_PROCESSES
    assert bench_scale.auto_robots_per_process(64, 16) == 4


def test_graph_shapes() -> None:
    assert bench_scale.graph_edges("chain", 4) == ["leader -> f1", "f1 -> f2", "f2 -> f3"]
    assert bench_scale.graph_edges("ring", 5) == ["leader -> f1", "f1 -- f2", "f2 -- f3",
                                                  "f3 -- f4", "f4 -- f1"]
    edges = bench_scale.graph_edges("random", 32, seed=3)
    assert edges == bench_scale.graph_edges("random", 32, seed=3)  # reproducible
    assert edges != bench_scale.graph_edges("random", 32, seed=4)
    assert len(edges) == len(set(edges)) == 31 + 31 // 4  # a tree plus the extra edges
    heard = [e.split("->")[1].strip() for e in edges]
    assert all(heard.count(f) >= 1 for f in bench_scale.follower_names(32))


def test_bad_graph_and_size_are_one_error() -> None:
    with pytest.raises(bench_scale.BenchError, match="unknown graph"):
        bench_scale.graph_edges("star", 8)
    with pytest.raises(bench_scale.BenchError, match="at least one follower"):
        bench_scale.graph_edges("chain", 1)


def test_probed_robots_spread_over_the_swarm() -> None:
    assert bench_scale.probed_robots(4) == ["leader", "f1", "f2", "f3"]
    picked = bench_scale.probed_robots(64)
    assert len(picked) == bench_scale.PROBE_ROBOTS
    assert picked[0] == "leader" and picked[-1] == "f63"


def _ticks(gaps_ms: list[float]) -> list[tuple[int, int]]:
    """(stamp, wall) of ticks 20 ms of simulated time apart, ``gaps_ms`` apart in wall time."""
    out, wall = [(20_000_000, 1_000_000_000)], 1_000_000_000
    for k, gap in enumerate(gaps_ms, start=2):
        wall += int(gap * 1e6)
        out.append((k * 20_000_000, wall))
    return out


def test_clock_figures_on_time_and_with_stalls() -> None:
    on_time = probe.clock_figures(_ticks([20.0] * 99), 50.0)
    assert on_time["rtf"] == pytest.approx(1.0)
    assert on_time["miss_pct"] == 0.0 and on_time["ticks"] == 100
    # jitter below a period is no miss; a tick 60 ms after the previous one is (40 ms late)
    jittery = probe.clock_figures(_ticks([20.0] * 48 + [39.0, 1.0] + [20.0] * 48 + [60.0]),
                                        50.0)
    assert jittery["miss_pct"] == pytest.approx(100.0 / 99)
    assert jittery["max_gap_ms"] == pytest.approx(60.0)
    assert jittery["rtf"] == pytest.approx(99 * 20.0 / (96 * 20.0 + 39.0 + 1.0 + 60.0))
    # t = 0 (published when the clock starts) and repeated stamps are left out
    assert probe.clock_figures([(0, 0), *_ticks([20.0] * 9), (200_000_000, 9)],
                                     50.0)["ticks"] == 10


def test_latency_pairs_each_command_with_the_odometry_it_answers() -> None:
    ms = 1_000_000
    odom = [(t * 20 * ms, t * 20 * ms + 5 * ms) for t in range(6)]  # published 5 ms after ticks
    # answers (slip_estimate, stamped with the odometry's time) and the commands just before them
    answers = [(0, 6 * ms + 10), (20 * ms, 26 * ms + ms // 2 + 10), (60 * ms, 87 * ms + 10),
               (80 * ms, 86 * ms + 10)]  # 60 ms answered after the 80 ms odometry: late
    cmd = [6 * ms, 26 * ms + ms // 2, 86 * ms, 87 * ms]
    got = probe.latency_figures(odom, answers, cmd)
    assert got.latencies_ms == pytest.approx([1.0, 1.5, 22.0, 1.0])
    assert (got.answered, got.late, got.unanswered) == (4, 1, 2)  # 40 ms and 100 ms: no answer
    # odometry published outside the window is not counted
    got = probe.latency_figures(odom, answers, cmd, since_ns=10 * ms, until_ns=70 * ms)
    assert got.latencies_ms == pytest.approx([1.5, 22.0]) and got.unanswered == 1
    # an answer with no command published between the odometry and it: the answer's own time
    got = probe.latency_figures([(0, 5 * ms)], [(0, 7 * ms)], [4 * ms])
    assert got.latencies_ms == pytest.approx([2.0])
    assert probe.percentile([1.0, 2.0, 3.0, 4.0], 50) == pytest.approx(2.5)
    assert math.isnan(probe.percentile([], 99))


def _bench(*args: str, domain: int, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "bench", "scale", *args],
                          env=dds.environment(domain), cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["--sizes", "1"], "N must be >= 2"),
    (["--duration", "0"], "--duration must be > 0"),
    (["--robots-per-process", "-2"], "--robots-per-process must be >= 1"),
    (["--domain-id", "999"], "--domain-id must be in"),
])
@pytest.mark.graph
def test_bad_input_is_one_line(args: list[str], message: str, domain_id: int) -> None:
    done = _bench(*args, domain=domain_id, timeout=30.0)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]
    assert message in done.stderr and "Traceback" not in done.stderr


@pytest.mark.graph
def test_smoke_run_prints_plausible_figures(domain_id: int) -> None:
    done = _bench("--smoke", "--json", "--domain-id", str(domain_id), "--quiet", domain=domain_id,
                  timeout=150.0)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout)
    (row,) = report["results"]
    assert row["error"] == ""
    assert (row["graph"], row["robots"]) == ("chain", bench_scale.SMOKE_SIZES[0])
    assert 0.0 < row["rtf"] <= 1.2
    assert row["ticks"] >= 2  # 3 s at 50 Hz is 150 ticks; an overloaded machine gives far fewer
    assert 0.0 <= row["miss_pct"] <= 100.0
    assert 0.0 < row["latency_p50_ms"] <= row["latency_p99_ms"] < 1000.0
    assert row["answered"] > 0 and 0 <= row["late"] <= row["answered"]
    assert 0.0 < row["cpu_pct_per_robot"] < 200.0
    assert 10.0 < row["rss_mb_per_robot"] < 2000.0  # a Python process with rclpy is > 30 MB
    assert row["probed"] == ["leader", "f1", "f2", "f3"]


def test_saved_results_print_again() -> None:
    done = bench_scale.CaseResult("ring", 16, 4, 4, "events", 20.0, 200, (1.0, 2.0, 3.0),
                                  rtf=0.5, latency_p50_ms=1.25, answered=10, late=1)
    failed = bench_scale.CaseResult("chain", 64, 16, 4, "single", 20.0, 201, (4.0, 5.0, 6.0),
                                    error="swarm did not come up within 30 s")
    again = bench_scale.from_json(bench_scale.to_json([done, failed]))
    assert [r.graph for r in again] == ["ring", "chain"]
    assert again[0].rtf == 0.5 and math.isnan(again[0].miss_pct)
    assert again[0].load_before == (1.0, 2.0, 3.0)
    table = bench_scale.markdown_table(again)
    assert "| ring | 16 | 4 (4) | events | 0.500 |" in table and "1.25 ms" in table
    assert "10.0 %" in table  # late answers: 1 of 10
    assert "failed: swarm did not come up within 30 s" in table
    with pytest.raises(bench_scale.BenchError, match="not a results file"):
        bench_scale.from_json('{"results": [{"graph": "ring"}]}')


@pytest.mark.graph
def test_costs_prints_every_operation(domain_id: int) -> None:
    done = _bench("--costs", "--domain-id", str(domain_id), domain=domain_id, timeout=60.0)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [line for line in done.stdout.splitlines() if line.startswith("| ") and " us |" in line]
    assert len(rows) == 6
    for row in rows:
        value = float(row.rsplit("|", 2)[1].strip().removesuffix(" us"))
        assert 0.1 < value < 100_000.0, row  # microseconds: a call takes more than 0.1 us


def test_no_domain_of_the_tests_or_benchmarks_has_ports_among_ephemeral_ones() -> None:
    """A domain's RTPS ports (7400 + 250 d, a block of 250) inside Linux's ephemeral range can be
    held by any process's outgoing socket: DDS then takes another port, and a socket of some other
    program can sit on a port of the domain (a false alarm of test_network_isolation, seen)."""
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except OSError:
        low, high = 32768, 60999  # Linux's default
    blocks = {d for pid in range(1000) for d in dds.test_domains(pid)} | set(bench_scale.DOMAINS)
    for domain in sorted(blocks):
        first = 7400 + 250 * domain
        assert first + 249 < low or first > high, f"domain {domain}: ports {first}-{first + 249}"
