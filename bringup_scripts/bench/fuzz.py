"""``swarm bench fuzz``: ``swarm check`` on mutated shipped topologies, counted (issue 26, item 5).

Each shipped topology is mutated ``--per-file`` times, reproducibly from ``--seed``: bytes cut,
inserted, replaced or repeated, with a vocabulary of what breaks YAML loaders and parsers (tags
whose constructors raise, integers past Python's 4300-digit limit, subnormal rates, long edge
lines, anchors, tabs, NUL bytes). Every mutant goes through the CLI's own entry point in this
process, and is counted as refused (exit 2, one line on stderr), valid (exit 0), a crash (any
other outcome: a traceback, more than one line) or slow (over ``--limit`` seconds). The gating
suite runs a few hundred of the same mutants (tests/test_bad_input.py); this is the long run.
``--write DIR`` only writes the mutants, so that another version of the stack can check the same
files.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

CHUNKS = (b"\t", b"\n", b"  ", b": ", b"- ", b"[", b"{", b"&a ", b"*a", b".nan", b"\xff", b"\x00",
          b"---\n", b"<<: ", b"!!python/object ", b"'", b'"', b"!!float 'abc' ", b"!!int 'abc' ",
          b"!!bool 'maybe' ", b"!!binary x ", b"!!timestamp 2020-13-45 ", b"!!str ", b"? ",
          b"9" * 4301, b"0x" + b"f" * 4000, b"5.0e-324", b"1e400", b"-0.0", b" -> ", b" -- ",
          b"f" * 120_000, b"0o777", b"0b101", b"1_000", b"~", b"!!set ", b"!!omap ")


DAMAGE = ("cut", "insert", "replace", "repeat")


def damage(text: bytearray, at: int, what: str, chunk: bytes) -> None:
    """Damage ``text`` in place at ``at``: cut ``chunk``'s length, insert or overwrite ``chunk``,
    or repeat the 40 bytes there."""
    if what == "cut":
        del text[at:at + len(chunk)]
    elif what == "insert":
        text[at:at] = chunk
    elif what == "replace":
        text[at:at + len(chunk)] = chunk
    else:
        text[at:at] = text[at:at + 40]


def mutants(seed: int, per_file: int) -> list[tuple[str, bytes]]:
    """(name, text) of ``per_file`` mutants of each shipped topology."""
    from bringup_scripts.bringup import topology_file

    rng = random.Random(seed)
    out = []
    for name in topology_file.shipped_names():
        original = topology_file.resolve(name).read_bytes()
        for k in range(per_file):
            text = bytearray(original)
            for _ in range(rng.randint(1, 4)):
                at = rng.randint(0, len(text))
                chunk = rng.choice(CHUNKS) if rng.random() < 0.7 else bytes(
                    rng.randrange(256) for _ in range(rng.randint(1, 8)))
                damage(text, at, rng.choice(DAMAGE), chunk)
            out.append((f"{Path(name).stem}_{k:04d}.yaml", bytes(text)))
    return out


def check_one(path: Path, swarm: Callable[[list[str]], int]) -> tuple[str, float, str]:
    """(outcome, seconds, the last line said) of ``swarm check PATH`` in this process, through
    ``swarm`` (the CLI's entry point, ``bringup_scripts.cli.main``, handed down by the CLI)."""
    err, out = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = swarm(["check", str(path)])
    except BaseException as exc:  # noqa: BLE001 - what a crash is, is what this counts
        return "crash", time.perf_counter() - start, f"{exc.__class__.__name__}: {exc}"[:200]
    elapsed = time.perf_counter() - start
    lines = err.getvalue().splitlines()
    if code == 0:
        return "valid", elapsed, ""
    if code == 2 and len(lines) == 1 and lines[0].startswith("swarm: error: "):
        return "refused", elapsed, lines[0][:200]
    return "crash", elapsed, (lines[-1] if lines else f"exit {code}")[:200]


def run(args: argparse.Namespace, swarm: Callable[[list[str]], int]) -> int:
    """``swarm bench fuzz``; ``swarm``: the CLI's entry point (``bringup_scripts.cli.main``)."""
    cases = mutants(args.seed, args.per_file)
    folder = Path(args.write) if args.write else None
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        where = folder or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        for name, text in cases:
            (where / name).write_bytes(text)
        if folder is not None:
            print(f"swarm: wrote {len(cases)} mutants to {folder}")
            return 0
        counts: dict[str, int] = {"refused": 0, "valid": 0, "crash": 0, "slow": 0}
        worst = (0.0, "")
        crashes: list[dict[str, Any]] = []
        for name, _ in cases:
            outcome, seconds, said = check_one(where / name, swarm)
            counts[outcome] += 1
            if seconds > args.limit:
                counts["slow"] += 1
            if seconds > worst[0]:
                worst = (seconds, name)
            if outcome == "crash" and len(crashes) < 10:
                crashes.append({"file": name, "said": said})
    figures = {"mutants": len(cases), "seed": args.seed, **counts, "limit_s": args.limit,
               "slowest_s": round(worst[0], 3), "slowest": worst[1], "crashes": crashes}
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(f"swarm check on {len(cases)} mutants of the shipped topologies (seed {args.seed}): "
              f"{counts['refused']} refused in one line, {counts['valid']} valid, "
              f"{counts['crash']} crashes, {counts['slow']} over {args.limit:g} s "
              f"(slowest {worst[0]:.2f} s: {worst[1]})")
        for c in crashes:
            print(f"  crash: {c['file']}: {c['said']}")
    return 1 if counts["crash"] or counts["slow"] else 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--per-file", type=int, default=400, help="mutants of each shipped topology")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--limit", type=float, default=2.0, help="seconds a check may take")
    p.add_argument("--write", default=None, metavar="DIR", help="only write the mutants to DIR")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
