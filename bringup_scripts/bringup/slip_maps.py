"""Slip maps between runs (issue 28 item 4): ``swarm run --slip-map FILE`` starts every robot
from a saved map, ``--save-slip-map FILE`` (and ``swarm report --save-slip-map``) saves a run's
merged map from its bag. The file format: :func:`swarm_ros.slip_map.save`.

A run with a saved map runs a copy of its topology whose ``slip_map`` section names the file
(taking the file's grid where the topology has no section): every host process, and the bag's
copy of the topology, then say the same."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import yaml

from bringup_scripts.bags.reader import bag_topics, read_messages
from bringup_scripts.bringup import topology_file
from formation_core import slipmap
from formation_core.slipmap import MapGrid, SlipMap
from formation_core.topology import Role, TopologyError
from swarm_ros import convert, params, topics
from swarm_ros.slip_map import MapFileError, cells_of_message, file_grid, load, save


class SlipMapError(ValueError):
    """A saved map or a bag's maps that cannot be used (one line)."""


def _file_grid(saved: Path) -> dict[str, Any]:
    """The saved map's grid as a topology's ``slip_map`` keys."""
    try:
        grid = file_grid(saved)
    except MapFileError as error:
        raise SlipMapError(str(error)) from None
    return {"cell_m": grid.cell_m, "x": list(grid.x_m), "y": list(grid.y_m)}


def with_saved_map(topology_path: str, saved: str | Path) -> tuple[Path, Any]:
    """A copy of the topology at ``topology_path`` that starts every robot from the saved map
    ``saved`` (checked: it is read on the topology's grid), in a directory of its own; returns
    its path and a function that removes it."""
    saved = Path(saved).resolve()
    source = topology_file.resolve(topology_path)
    data = yaml.safe_load(source.read_text())
    section = dict(data.get("slip_map") or {}) if isinstance(data, dict) else {}
    if not isinstance(data, dict):
        raise SlipMapError(f"{source}: not a topology")
    if "slip_map" not in data:
        section.update(_file_grid(saved))
    section["file"] = str(saved)
    data["slip_map"] = section
    folder = Path(tempfile.mkdtemp(prefix="swarm_slip_map_"))
    copy = folder / source.name
    copy.write_text(f"# {source} with the saved slip map {saved} (swarm run --slip-map)\n"
                    + yaml.safe_dump(data, sort_keys=False))

    def remove() -> None:
        copy.unlink(missing_ok=True)
        folder.rmdir()

    try:
        topology = topology_file.load(copy)
        assert topology.slip_map is not None
        bounds = (0.5, 5.0)
        for robot in topology.robots:  # every robot's slip bounds must take the saved slips
            node = params.LEADER_CONTROLLER if robot.role is Role.LEADER else params.FOLLOWER
            p = {**params.node_defaults(node), **robot.controller_overrides}
            bounds = (max(bounds[0], float(p["slip_min"])), min(bounds[1], float(p["slip_max"])))
        load(saved, topology.slip_map, bounds)
    except (TopologyError, MapFileError) as error:
        remove()
        raise SlipMapError(str(error).replace(str(copy), str(source))) from None
    return copy, remove


def merged_map(bag_dir: str | Path) -> tuple[SlipMap, MapGrid, float]:
    """The merged map of a run: every robot's last published map, merged at the latest of their
    stamps (as a robot merges its neighbours'); SlipMapError if the bag has none."""
    names = [t for t, kind in bag_topics(bag_dir).items() if kind == topics.SLIP_MAP_TYPE]
    if not names:
        raise SlipMapError(f"{bag_dir}: no slip map in the bag (its topology has no slip_map "
                           "section)")
    last: dict[str, Any] = {}
    for m in read_messages(bag_dir, names):
        last[m.topic] = m.message
    grid: MapGrid | None = None
    merged: SlipMap | None = None
    t_s = max(convert.stamp_ns(m.header.stamp) / convert.NS_PER_S for m in last.values())
    for topic in sorted(last):
        msg = last[topic]
        mine = MapGrid(float(msg.cell_m), (msg.x_min, msg.x_min + msg.columns * msg.cell_m),
                       (msg.y_min, msg.y_min + msg.rows * msg.cell_m))
        if grid is None:
            grid = mine
        elif not grid.same(mine):
            raise SlipMapError(f"{bag_dir}: {topic} is on another grid than the others")
        one = slipmap.map_of(cells_of_message(msg), grid)
        merged = one if merged is None else slipmap.merge(merged, one, t_s, grid.drift_per_s)
    assert grid is not None and merged is not None
    return merged, grid, t_s


def save_merged(bag_dir: str | Path, path: str | Path) -> int:
    """Save the run's merged map (:func:`merged_map`) to ``path``; returns its cells."""
    merged, grid, t_s = merged_map(bag_dir)
    return save(path, merged, grid, t_s)
