"""``swarm bench kill``: what a SIGKILL of a whole run loses (issue 26, item 6).

Each round starts ``swarm run TOPOLOGY`` in real time in a session of its own (own DDS domain),
follows its ``/clock`` from this process, kills the whole session with SIGKILL at a random
simulated time between ``--from`` and ``--to`` seconds, checks that ``swarm report`` names
``swarm recover`` for the cut bag, recovers it with ``swarm recover``, and measures the data lost:
the simulated time of the kill (the newest ``/clock`` tick heard by then) minus the newest log
time in the recovered bag. Prints each round and the minimum, mean and maximum.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from swarm_ros import dds

REPO = Path(__file__).resolve().parents[2]


def _cli(*args: str, domain: int, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", *args], cwd=REPO,
                          env=dds.environment(domain), capture_output=True, text=True, **kwargs)


def one_kill(topology: str, at_s: float, out: Path, name: str, domain: int) -> dict[str, Any]:
    """One round: the figures of a run killed at ``at_s`` of simulated time."""
    from bringup_scripts.bags.reader import read_raw
    from bringup_scripts.bench.probe import Probe

    probe = Probe(domain, [])
    proc = subprocess.Popen(
        [sys.executable, "-m", "bringup_scripts.cli", "run", topology, "--duration",
         str(at_s + 30.0), "--out", str(out), "--name", name, "--quiet"], cwd=REPO,
        env=dds.environment(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    try:
        deadline = time.monotonic() + at_s * 3 + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if probe.ticks and max(t[0] for t in probe.ticks[-5:]) >= at_s * 1e9:
                break
            time.sleep(0.005)
        killed_ns = time.time_ns()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        time.sleep(0.2)  # ticks already on their way to the probe
        heard = [stamp for stamp, _, received in probe.ticks if received <= killed_ns]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        probe.close()
    bag = out / name
    report = _cli("report", str(bag), domain=domain, timeout=120)
    says = (report.stderr.strip().splitlines() or [""])[-1]
    recovered = _cli("recover", str(bag), domain=domain, timeout=300)
    last_ns = max((m.log_time_ns for m in read_raw(bag)), default=0)
    kill_s = max(heard, default=0) / 1e9
    return {"at_s": round(kill_s, 3), "last_recorded_s": round(last_ns / 1e9, 3),
            "lost_s": round(kill_s - last_ns / 1e9, 3), "report_said": says,
            "report_names_swarm_recover": "swarm recover" in says,
            "recovered": recovered.returncode == 0}


def run(args: argparse.Namespace) -> int:
    rng = random.Random(args.seed)
    first = args.domain_id if args.domain_id is not None else dds.test_domains(os.getpid())[0]
    dds.configure(first)
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for k in range(args.kills):
            at = rng.uniform(args.start, args.end)
            r = one_kill(args.topology, at, out, f"kill{k:02d}", first + (k % 3))
            rounds.append(r)
            if not args.json:
                print(f"kill {k + 1:2d}/{args.kills}: at t = {r['at_s']:.2f} s, last recorded "
                      f"{r['last_recorded_s']:.2f} s, lost {r['lost_s']:.3f} s; recovered "
                      f"{'yes' if r['recovered'] else 'NO'}; report before recovery names "
                      f"'swarm recover': {'yes' if r['report_names_swarm_recover'] else 'NO'}",
                      flush=True)
    lost = [r["lost_s"] for r in rounds]
    figures = {"topology": args.topology, "kills": len(rounds), "rounds": rounds,
               "lost_s_min": min(lost), "lost_s_mean": round(sum(lost) / len(lost), 3),
               "lost_s_max": max(lost), "target_s": 0.1,
               "all_recovered": all(r["recovered"] for r in rounds),
               "all_name_swarm_recover": all(r["report_names_swarm_recover"] for r in rounds)}
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(f"{len(rounds)} kills of {args.topology}: data lost min {min(lost):.3f} s, mean "
              f"{figures['lost_s_mean']:.3f} s, max {max(lost):.3f} s (target 0.1 s); "
              f"{sum(r['recovered'] for r in rounds)} recovered")
    ok = figures["all_recovered"] and figures["all_name_swarm_recover"]
    return 0 if ok and max(lost) <= 0.1 else 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--topology", default="triangle.yaml")
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--from", dest="start", type=float, default=5.0,
                   help="earliest simulated time of a kill [s]")
    p.add_argument("--to", dest="end", type=float, default=15.0,
                   help="latest simulated time of a kill [s]")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=None, help="keep the bags here (default: a temp dir)")
    p.add_argument("--domain-id", type=int, default=None, help="first of the 3 domains used")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
