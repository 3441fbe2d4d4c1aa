"""Reading topology files from disk (the parsing itself is the pure ``formation_core.topology``)."""
from __future__ import annotations

from pathlib import Path

import yaml

from formation_core.topology import Topology, TopologyError, parse_topology
from swarm_ros import params

SHIPPED = Path(__file__).with_name("topologies")

NODE_KINDS = {
    "leader": params.LEADER_CONTROLLER,
    "follower": params.FOLLOWER,
    "observer": params.OBSERVER,
}


def resolve(name_or_path: str | Path) -> Path:
    """A path as given, or the shipped topology of that file name (``triangle.yaml``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = SHIPPED / path.name
    if shipped.is_file() and not path.parent.parts:
        return shipped
    raise TopologyError(f"{name_or_path}: no such topology file (shipped: {', '.join(shipped_names())})")


def shipped_names() -> list[str]:
    return sorted(p.name for p in SHIPPED.glob("*.yaml"))


def load(name_or_path: str | Path) -> Topology:
    """Read, parse and validate a topology file; every problem is one ``TopologyError`` line."""
    path = resolve(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise TopologyError(f"{path}: {where}: not valid YAML ({problem})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TopologyError(f"{path}: cannot read ({exc})") from None
    defaults = {kind: params.node_defaults(node) for kind, node in NODE_KINDS.items()}
    return parse_topology(data, str(path), defaults)
