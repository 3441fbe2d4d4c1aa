"""What the ``swarm`` commands share on their command lines: the argument types (argparse
``type=`` callables) and the parser class (:class:`SwarmParser`)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any


def _number(kind: Callable[[str], float], ok: Callable[[float], bool],
            form: str) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` where ``ok`` takes it, else the usage error ``form``."""
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"{text!r}: must be {form}")
        return value

    return parse


positive_float = _number(float, lambda v: v > 0.0, "a number > 0")
non_negative_float = _number(float, lambda v: v >= 0.0, "a number >= 0")
positive_int = _number(int, lambda v: v >= 1, "an integer >= 1")
port = _number(int, lambda v: 1 <= v <= 65535, "a TCP port, 1..65535")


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


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


class SwarmParser(argparse.ArgumentParser):
    """The parser of ``swarm`` and of each of its commands (subparsers take their parent's class).

    No option takes an optional value (argparse's ``nargs="?"``, which swallows the positional
    after it: ``--foxglove triangle.yaml`` was a port). An option with a default value is a flag,
    ``--foxglove``, beside the option that gives the value, ``--foxglove-port PORT``: the two
    share one ``dest``. The spellings of the former optional value still mean that value:
    ``--foxglove=9000`` and ``--foxglove 9000`` (an integer after the flag) are read as
    ``--foxglove-port 9000``; any other word after the flag is left to the positionals.
    """

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        args = list(sys.argv[1:] if args is None else args)
        self._words = args  # for error()
        return super().parse_known_args(self._spelled_out(args), namespace)

    def _value_option(self, flag: str) -> str | None:
        """The option that gives ``flag``'s value (same dest, one value), if ``flag`` is a flag."""
        action = self._option_string_actions.get(flag)
        if action is None or action.nargs != 0:
            return None
        for other in self._actions:
            if (other.dest == action.dest and other.nargs is None and other.option_strings
                    and other.option_strings[0].startswith(flag + "-")):
                return other.option_strings[0]
        return None

    def _spelled_out(self, args: list[str]) -> list[str]:
        out: list[str] = []
        k = 0
        while k < len(args):
            arg = args[k]
            if arg == "--":  # the rest is positionals
                return out + args[k:]
            name, sep, value = arg.partition("=")
            valued = self._value_option(name) if name.startswith("--") else None
            if valued is not None and sep:
                out += [valued, value]
            elif valued is not None and k + 1 < len(args) and _is_int(args[k + 1]):
                out += [valued, args[k + 1]]
                k += 1
            else:
                out.append(arg)
            k += 1
        return out

    def error(self, message: str):  # type: ignore[override]
        """Usage error (exit 2); a positional that an option of several values took is said."""
        words = getattr(self, "_words", [])
        took = [s for a in self._actions if a.nargs in ("+", "*") for s in a.option_strings
                if s in words]
        if took and "the following arguments are required" in message:
            message += (f" ({took[0]} takes every word after it: give the positional arguments "
                        "first, or end its list with --)")
        super().error(message)


def json_text(data: Any) -> str:
    """``--json`` output: one JSON document, a figure that is not a number (NaN, inf) as null
    (as ``swarm report --json`` says a metric it cannot compute), so that any JSON reader takes it."""
    def finite(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: finite(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [finite(v) for v in value]
        return value

    return json.dumps(finite(data), indent=2, allow_nan=False)
