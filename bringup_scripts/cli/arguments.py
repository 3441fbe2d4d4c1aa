"""The argument types the ``swarm`` commands share (argparse ``type=`` callables)."""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a number > 0")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer >= 1")
    return value


def at_spec(form: str, example: str) -> Callable[[str], tuple[str, float]]:
    """An argparse type for NAME@T (T a simulated time >= 0 s)."""

    def parse(text: str) -> tuple[str, float]:
        name, sep, at = text.partition("@")
        try:
            value = float(at)
        except ValueError:
            value = math.nan
        if not sep or not name or not math.isfinite(value) or value < 0:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {form}, e.g. {example}")
        return name, value

    return parse


kill_spec = at_spec("ROBOT@T", "f2@10")
