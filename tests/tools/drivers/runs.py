"""Runs of triangle.yaml with f2 on the stand-in driver, in a loop: how many complete, and how well.

    python tests/tools/drivers/runs.py --kind timer --runs 10 [--lockstep] [--duration 20]
    python tests/tools/drivers/runs.py --kind sim --runs 1 --lockstep   # f2 on sim_robot

Each run: f2's wheels slip 1.3 / 1.2, f2 declared ``driver: external`` (``--kind sim``: on
sim_robot, the reference), the driver started first, then ``swarm run``. Prints one line per run
(exit code, formation RMSE after 10 s, f2's slip error, whether the robots' topics are identical
to the first completed run's) and a summary; exit 0 when every run completed. Long: not a test
(tests/test_clock.py runs a few).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(REPO))  # run as a script from a checkout

from bringup_scripts.bags.reader import read_raw  # noqa: E402
from bringup_scripts.bringup import topology_file  # noqa: E402
from swarm_ros import dds  # noqa: E402

DRIVER = Path(__file__).with_name("unicycle_driver.py")
SLIP = (1.3, 1.2)
ROBOT = "f2"


def topology(folder: Path, kind: str) -> Path:
    """triangle.yaml with f2's wheels slipping 1.3 / 1.2, and f2 external unless ``kind`` is sim."""
    data = yaml.safe_load((topology_file.SHIPPED / "triangle.yaml").read_text())
    data["name"] = f"triangle_{kind}"
    for r in data["robots"]:
        if r["name"] == ROBOT:
            r["slip"] = {"left": SLIP[0], "right": SLIP[1]}
            if kind != "sim":
                r["driver"] = "external"
    path = folder / f"triangle_{kind}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def driver_command(kind: str, pose: tuple[float, float, float]) -> list[str]:
    import math

    x, y, th = pose
    return [sys.executable, str(DRIVER), "--ns", ROBOT, "--kind", kind, "--slip", *map(str, SLIP),
            "--x", repr(x), "--y", repr(y), "--theta-deg", repr(math.degrees(th))]


def robot_digest(bag: Path, robots: list[str]) -> str:
    """A digest of the robots' topics: each topic's messages (stamps and contents) in order;
    how topics interleave at one instant is not part of it."""
    per_topic: dict[str, list[bytes]] = {}
    prefixes = tuple(f"/{r}/" for r in robots)
    for m in read_raw(bag):
        if m.topic.startswith(prefixes):
            per_topic.setdefault(m.topic, []).append(m.data)
    h = hashlib.sha256()
    for topic in sorted(per_topic):
        h.update(topic.encode())
        for data in per_topic[topic]:
            h.update(len(data).to_bytes(4, "little") + data)
    return h.hexdigest()[:16]


def one_run(path: Path, kind: str, out: Path, name: str, domain: int, args: argparse.Namespace
            ) -> dict:
    topo = topology_file.load(path)
    env = dds.environment(domain)
    driver = None if kind == "sim" else subprocess.Popen(
        driver_command(kind, topo.robot(ROBOT).initial_pose), env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    cmd = [sys.executable, "-m", "bringup_scripts.cli", "run", str(path), "--duration",
           str(args.duration), "--out", str(out), "--name", name, "--json", "--quiet"]
    if args.lockstep:
        cmd.append("--lockstep")
    if args.system_time:
        cmd.append("--system-time")
    started = time.monotonic()
    try:
        run = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True,
                             timeout=args.timeout)
        code, stdout, stderr = run.returncode, run.stdout, run.stderr
    except subprocess.TimeoutExpired:
        code, stdout, stderr = -1, "", "timed out"
    finally:
        if driver is not None:
            driver.terminate()
            try:
                driver.wait(10)
            except subprocess.TimeoutExpired:
                driver.kill()
    row = {"code": code, "wall_s": time.monotonic() - started,
           "error": stderr.strip().splitlines()[-1] if code and stderr.strip() else ""}
    if code == 0:
        m = json.loads(stdout)
        est = m["slip_estimate"].get(ROBOT)
        row.update(formation=m["formation_rmse_after_10s_m"],
                   f2=m["follower_rmse_after_10s_m"].get(ROBOT),
                   absent=m.get("absent", {}).get(ROBOT),
                   slip_error=None if est is None else max(abs(est["left"] - SLIP[0]),
                                                           abs(est["right"] - SLIP[1])),
                   digest=robot_digest(out / name, [r.name for r in topo.robots]))
    return row


def _m(value: float | None, unit: str = " m") -> str:
    return "none" if value is None else f"{value:.4f}{unit}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kind", choices=("timer", "clock", "command", "system", "sim"),
                   required=True)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--lockstep", action="store_true")
    p.add_argument("--system-time", action="store_true", help="the swarm on system time")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--timeout", type=float, default=240.0, help="wall seconds a run may take")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "150")))
    p.add_argument("--out", type=Path, default=None, help="keep the bags here")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be >= 1")
    out = args.out or Path(tempfile.mkdtemp(prefix="driver-runs-"))
    out.mkdir(parents=True, exist_ok=True)
    path = topology(out, args.kind)
    rows, first = [], None
    for k in range(args.runs):
        row = one_run(path, args.kind, out, f"{args.kind}_{k}", args.domain, args)
        rows.append(row)
        if row["code"] == 0:
            first = first or row["digest"]
            print(f"run {k + 1}: ok in {row['wall_s']:.0f} s, formation RMSE after 10 s "
                  f"{_m(row['formation'])} (f2 {_m(row['f2'])}), f2 slip error "
                  f"{_m(row['slip_error'], '')}, robot topics "
                  f"{'identical' if row['digest'] == first else 'DIFFER'} ({row['digest']})"
                  + (f"; f2 took no part: {row['absent']}" if row["absent"] else ""), flush=True)
        else:
            print(f"run {k + 1}: FAILED (exit {row['code']}): {row['error']}", flush=True)
    done = [r for r in rows if r["code"] == 0]
    took_part = [r for r in done if r["f2"] is not None and r["slip_error"] is not None]
    same = sum(r["digest"] == first for r in done)
    clock = " lockstep" if args.lockstep else " system time" if args.system_time else " real time"
    print(f"{args.kind}{clock}: {len(done)} of {len(rows)} runs completed, {same} of {len(done)} "
          f"with identical robot topics, f2 took part in {len(took_part)}"
          + (f", formation after 10 s {min(r['formation'] for r in took_part):.4f}-"
             f"{max(r['formation'] for r in took_part):.4f} m (f2 "
             f"{min(r['f2'] for r in took_part):.4f}-{max(r['f2'] for r in took_part):.4f} m), "
             f"f2 slip error <= {max(r['slip_error'] for r in took_part):.4f}"
             if took_part else "") + f" (bags: {out})")
    return 0 if len(took_part) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
