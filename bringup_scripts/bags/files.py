"""A bag directory: what every part of the bags room shares.

A bag is a directory in the layout ROS 2 Jazzy ``ros2 bag record -s mcap`` produces::

    <bag_dir>/metadata.yaml            rosbag2 metadata, version 9
    <bag_dir>/<bag_dir.name>_0.mcap    MCAP, profile "ros2", CDR messages, ros2msg schemas

Messages are the raw CDR bytes rclpy hands to ``raw=True`` subscriptions, so recording needs no
deserialization (the writer: :mod:`bringup_scripts.bags.writer`). rosbag2 may split a bag into
several files (``<bag>_0.mcap``, ``<bag>_1.mcap``, ... in the order metadata.yaml lists them, each
with its own summary, channel and schema ids): the readers (:mod:`bringup_scripts.bags.reader`)
and the recovery (:mod:`bringup_scripts.bags.recover`) take every file, and know a topic by its
name. :func:`bag_files` is the one place that knows which files a bag has.

Here: the one error, metadata.yaml read and written (atomically, formatted like ``ros2 bag``'s),
the MCAP files of a bag, and the Jazzy typestore with the stack's own messages.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STATE_KEY = "slipswarm_bag_state"  # custom_data marker: provisional | closed | recovered
EMPTY_START_NS = 2**63 - 1  # rosbag2 writes time_point::max() as the start of an empty bag


class BagError(RuntimeError):
    """Bag cannot be created, written, recovered or read."""


# the stack's own messages (ros_ws/src/swarm_interfaces), registered in the typestore
OWN_TYPES = ("swarm_interfaces/msg/LeaderEstimate", "swarm_interfaces/msg/SlipMapCell",
             "swarm_interfaces/msg/SlipMap")
_INTERFACES_SOURCE = Path(__file__).resolve().parents[2] / "ros_ws" / "src"


def own_msg_definition(msgtype: str) -> str:
    """The ``.msg`` text of one of :data:`OWN_TYPES`: the installed package's (in a prefix of
    ``AMENT_PREFIX_PATH``, as on a Jazzy install, or in the venv it was built into), else the
    repository's source."""
    package, _, name = msgtype.split("/")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates = [Path(p, "share", package, "msg", f"{name}.msg") for p in (*prefixes, sys.prefix)]
    candidates.append(_INTERFACES_SOURCE / package / "msg" / f"{name}.msg")
    for path in candidates:
        if path.is_file():
            return path.read_text()
    raise BagError(f"{msgtype}: no definition ({', '.join(map(str, candidates))} missing)")


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy with :data:`OWN_TYPES`, built once."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype in OWN_TYPES:
        store.register(get_types_from_msg(own_msg_definition(msgtype), msgtype))
    return store


class _Dumper(yaml.SafeDumper):
    """Indent block sequences under their key, like yaml-cpp (and so ``ros2 bag``) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        return super().increase_indent(flow, False)

    def ignore_aliases(self, data: Any) -> bool:  # no &id001 anchors for shared sub-dicts
        return True


def dump_yaml(obj: Any) -> str:
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


class _FastDumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):  # type: ignore[misc]
    """libyaml's emitter (5x faster), no anchors; sequences not indented under their key."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_yaml_fast(obj: Any) -> str:
    """The same YAML document as :func:`dump_yaml`, formatted less like ``ros2 bag``: for the
    provisional metadata.yaml, rewritten at every registration."""
    return yaml.dump(obj, Dumper=_FastDumper, sort_keys=False, default_flow_style=False)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_bag_metadata(bag_dir: Path, info: dict[str, Any], dump: Callable[[Any], str]) -> None:
    """metadata.yaml of ``bag_dir`` written atomically: ``info`` under rosbag2's key."""
    _atomic_write(bag_dir / "metadata.yaml", dump({"rosbag2_bagfile_information": info}))


# libyaml's safe loader when PyYAML has it (the same documents, about 10x faster than the pure
# Python one: a 32-topic metadata.yaml took 0.1 s, a share of every swarm report)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_TRAILING_INDEX = re.compile(r"^(.*?)(\d+)$")


def _safe_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader


def bag_metadata(bag_dir: Path | str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of the bag's metadata.yaml; empty if the file
    is missing or is not rosbag2 metadata (a bag whose recorder was killed may have none)."""
    try:
        info = _safe_yaml((Path(bag_dir) / "metadata.yaml").read_text())
        info = info["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return {}
    return info if isinstance(info, dict) else {}


def _file_order(path: Path) -> tuple[str, int, str]:
    """Sort key of a bag's MCAP files found without metadata.yaml: rosbag2 names them
    ``<bag>_<index>.mcap``, so by name before the index, then by the index as a number (``_10``
    after ``_9``)."""
    match = _TRAILING_INDEX.match(path.stem)
    return (match[1], int(match[2]), path.name) if match else (path.stem, -1, path.name)


def bag_files(bag_dir: Path | str) -> list[Path]:
    """The MCAP files of a bag in their order: those metadata.yaml lists (``relative_file_paths``,
    rosbag2's order of recording), else every ``*.mcap`` of the directory by index.

    Raises
    ------
    BagError
        Not a directory, no MCAP file, a listed file missing, or a storage other than MCAP.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: " + ("not a bag directory" if bag_dir.exists()
                                         else "no such bag directory"))
    info = bag_metadata(bag_dir)
    storage = info.get("storage_identifier") or "mcap"
    if storage != "mcap":
        raise BagError(f"{bag_dir}: storage {storage!r}; only MCAP bags can be read")
    listed = info.get("relative_file_paths")
    if isinstance(listed, list) and listed and all(isinstance(p, str) for p in listed):
        paths = [bag_dir / Path(p).name for p in listed]
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise BagError(f"{bag_dir}: missing {', '.join(missing)}, listed in metadata.yaml")
        return paths
    paths = sorted((p for p in bag_dir.glob("*.mcap") if p.is_file()), key=_file_order)
    if not paths:
        raise BagError(f"{bag_dir}: not a bag (no metadata.yaml listing its files, no .mcap file)")
    return paths
