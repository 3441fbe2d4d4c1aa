"""Write tests/durations.json (the order tests/conftest.py schedules in: longest first) from the
output of a run with ``--durations=0``:

    make test PYTEST_ARGS=--durations=0 | tee /tmp/run.txt
    .venv/bin/python tests/tools/durations.py /tmp/run.txt

Each test's setup, call and teardown seconds are summed; tests under 0.5 s are left out (they
keep their collection order, after the listed ones).
"""
from __future__ import annotations

import json
import re
import sys
from collections import Counter
from pathlib import Path

LINE = re.compile(r"^([\d.]+)s (?:setup|call|teardown)\s+(\S+)")
OUT = Path(__file__).resolve().parents[1] / "durations.json"


def main(path: str) -> None:
    seconds: Counter[str] = Counter()
    for line in Path(path).read_text().splitlines():
        match = LINE.match(line)
        if match:
            seconds[match[2]] += float(match[1])
    kept = {test: round(s, 1) for test, s in seconds.most_common() if s >= 0.5}
    OUT.write_text(json.dumps(kept, indent=0) + "\n")
    print(f"{OUT}: {len(kept)} tests, {sum(kept.values()):.0f} s")


if __name__ == "__main__":
    main(sys.argv[1])
