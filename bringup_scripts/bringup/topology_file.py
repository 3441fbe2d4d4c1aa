"""Reading topology files from disk (the parsing itself is the pure ``formation_core.topology``).

Reading is bounded in time and memory: a file over :data:`MAX_BYTES` is refused unread; YAML is
parsed by libyaml (PyYAML's C loader: about 10x faster than the pure-Python one, and it refuses
nesting beyond 1000 levels, where the Python scanner's cost grows with depth per token); aliases are
never expanded (messages show values through a bounded repr, so an alias bomb costs nothing); and
nesting too deep for the constructor is one error line like any other.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from bringup_scripts.bringup.topology_parser import parse_topology, show
from formation_core.safety import SafetyError
from formation_core.topology import Topology, TopologyError
from swarm_ros import params

SHIPPED = Path(__file__).parents[1] / "topologies"
MAX_BYTES = 256 * 1024  # the shipped topologies are 1-2 kB; a 1000-robot swarm is about 150 kB
_SAFE_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when PyYAML has it

NODE_KINDS = {
    "leader": params.LEADER_CONTROLLER,
    "follower": params.FOLLOWER,
    "observer": params.OBSERVER,
    "safety": params.SAFETY_FILTER,
}


class _Loader(_SAFE_LOADER):
    """PyYAML's safe loader, refusing a key given twice in one mapping (PyYAML keeps the last one
    silently, so a second ``robots:`` would replace the first without a word)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # "<<: *base": merged keys may be overridden, that is the point
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:
                continue  # unhashable: the base class says so
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"duplicate key {show(key)}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def resolve(name_or_path: str | Path) -> Path:
    """A path as given, or the shipped topology of that file name (``triangle.yaml``)."""
    path = Path(name_or_path)
    try:
        if path.is_file():
            return path
        shipped = SHIPPED / path.name
        if shipped.is_file() and not path.parent.parts:
            return shipped
    except (OSError, ValueError) as exc:  # a name too long for the file system, a NUL byte
        raise TopologyError(f"{show(str(name_or_path))}: cannot read ({exc.__class__.__name__}: "
                            f"{getattr(exc, 'strerror', None) or exc})") from None
    raise TopologyError(f"{name_or_path}: no such topology file (shipped: {', '.join(shipped_names())})")


def shipped_names() -> list[str]:
    return sorted(p.name for p in SHIPPED.glob("*.yaml"))


def _yaml_problem(exc: yaml.YAMLError) -> tuple[str, str]:
    """(where, what) of a YAML error, each on one line."""
    mark = getattr(exc, "problem_mark", None)
    if mark is not None:
        where = f"line {mark.line + 1}, column {mark.column + 1}"
    elif isinstance(exc, yaml.reader.ReaderError):
        where = f"character {exc.position + 1}"
    else:
        where = "?"
    parts = [getattr(exc, "context", None), getattr(exc, "problem", None)]
    if isinstance(exc, yaml.reader.ReaderError):
        parts = [str(exc).splitlines()[0]]
    what = ", ".join(p for p in parts if p) or str(exc).splitlines()[0]
    what = " ".join(what.split())  # no newline, tab or run of spaces inside the line
    return where, what[:200]


def load(name_or_path: str | Path) -> Topology:
    """Read, parse and validate a topology file; every problem is one ``TopologyError`` line."""
    path = resolve(name_or_path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_BYTES + 1)
        if len(raw) > MAX_BYTES:
            raise TopologyError(f"{path}: too large for a topology file (over {MAX_BYTES} bytes)")
        text = raw.decode("utf-8")
        data = yaml.load(text, Loader=_Loader)  # a safe loader: no Python tags
    except yaml.YAMLError as exc:
        where, what = _yaml_problem(exc)
        raise TopologyError(f"{path}: {where}: not valid YAML ({what})") from None
    except RecursionError:
        raise TopologyError(f"{path}: not valid YAML (exceeded maximum nesting depth)") from None
    except UnicodeDecodeError as exc:
        raise TopologyError(f"{path}: cannot read (not UTF-8: {exc.reason} at byte {exc.start})"
                            ) from None
    except TopologyError:
        raise
    except Exception as exc:  # noqa: BLE001 - PyYAML's constructors raise what they meet
        # a scalar PyYAML's constructors cannot turn into its tag's type: !!float 'abc'
        # (ValueError), !!bool 'maybe' (KeyError), !!timestamp 2020-13-45 (AttributeError), an
        # integer of more than 4300 digits (ValueError: Python's limit for int(str))
        what = " ".join(str(exc).split())[:120] or exc.__class__.__name__
        raise TopologyError(f"{path}: not valid YAML (a value that cannot be read as its type: "
                            f"{what})") from None
    except OSError as exc:
        raise TopologyError(f"{path}: cannot read ({exc.strerror or exc})") from None
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    try:
        topology = parse_topology(data, str(path), defaults,
                                 set_by_topology=params.SET_BY_TOPOLOGY)
    except RecursionError:  # only a structure nested deeper than any topology
        raise TopologyError(f"{path}: exceeded maximum nesting depth") from None
    if topology.safety is not None:
        try:
            params.check_safety_overrides(topology.safety, topology.rate_hz)
        except SafetyError as exc:
            raise TopologyError(f"{path}: safety: {exc}") from None
    return topology
