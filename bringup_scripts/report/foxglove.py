"""A Foxglove layout for a topology or a bag: the robots in 3D on their TF tree, and the plots.

``swarm report BAG --foxglove-layout OUT.json`` writes the layout of a bag (its robots from the
topology copy ``swarm run`` keeps in it, else from its topics); ``python -m
bringup_scripts.report.foxglove TOPOLOGY|BAG`` prints it. docs/foxglove_layout.json is the
triangle's (``make demo``), and a test keeps it equal to what this module writes.

Panels: a 3D view following the world frame, with every robot's ``<robot>/odom`` and
``<robot>/base_link`` frames from ``/tf`` (sim_robot publishes them; so would a real robot's
driver and localization), its odometry, the leader's reference and, live, ``/swarm/markers``;
plots of the formation errors, the slip estimates and the followers' estimates of the leader's x;
the raw messages of one follower's estimate. With a slip map (a topology's ``slip_map`` section,
or a bag's ``/<robot>/slip_map``), the leader's map: its raw messages and a plot of its known
cells' slips (against the cell's place in the latest message). Open it in Foxglove (Layouts,
Import from file) with the bag or a live ``swarm run --foxglove``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from bringup_scripts.bags.reader import bag_topics
from bringup_scripts.bringup import plan, topology_file
from bringup_scripts.bringup.options import TOPOLOGY_COPY
from formation_core.topology import Role, Topology
from swarm_ros import topics

WORLD = "world"
MARKERS_TOPIC = "/swarm/markers"  # the live view's (bringup/live_view.py), not in bags
# matplotlib's tab10, as the figures of swarm report --plots: the leader first
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf")


class _Swarm:
    """What a layout needs: the robots in order, the leader, the followers, their odom topics."""

    def __init__(self, robots: list[str], leader: str | None, odom: dict[str, str],
                 extent_m: float, slip_map: bool = False) -> None:
        self.robots, self.leader, self.slip_map = robots, leader, slip_map
        self.followers = [r for r in robots if r != leader]
        self.odom, self.extent_m = odom, extent_m
        self.color = {r: PALETTE[k % len(PALETTE)] for k, r in enumerate(robots)}


def _of_topology(topology: Topology) -> _Swarm:
    ordered = sorted(topology.robots, key=lambda r: r.role is not Role.LEADER)  # stable: file order
    leader = next((r.name for r in ordered if r.role is Role.LEADER), None)
    extent = max((max(abs(r.initial_pose[0]), abs(r.initial_pose[1])) for r in ordered), default=1.0)
    return _Swarm([r.name for r in ordered], leader, {r.name: r.topic(topics.ODOM) for r in ordered},
                  extent, topology.slip_map is not None)


def _path(value: str, label: str, color: str, dashed: bool = False) -> dict[str, Any]:
    path = {"value": value, "label": label, "color": color, "enabled": True,
            "timestampMethod": "receiveTime", "showLine": True}
    if dashed:
        path["lineStyle"] = "dashed"
    return path


def _plot(title: str, unit: str, paths: list[dict[str, Any]], x_axis: str = "timestamp") -> dict[str, Any]:
    """A Plot panel: against time, or (``x_axis="index"``) the array of the latest message
    against its index."""
    return {"foxglovePanelTitle": title, "paths": paths, "showXAxisLabels": True,
            "showYAxisLabels": True, "showLegend": True, "legendDisplay": "left",
            "showPlotValuesInLegend": True, "isSynced": True, "xAxisVal": x_axis,
            "sidebarDimension": 160, "yAxisLabel": unit}


def _raw(title: str, topic: str) -> dict[str, Any]:
    return {"foxglovePanelTitle": title, "topicPath": topic, "diffEnabled": False,
            "diffMethod": "custom", "diffTopicPath": "", "showFullMessageForDiff": False,
            "expansion": "all"}


def _three_d(swarm: _Swarm, world: str) -> dict[str, Any]:
    # the grid covers the start with room to drive (the triangle's leader goes ~8 m out in 60 s)
    size = 2 * max(10, int(swarm.extent_m + 2.5))
    transforms: dict[str, Any] = {f"frame:{world}": {"visible": True}}
    shown: dict[str, Any] = {MARKERS_TOPIC: {"visible": True}}
    for r in swarm.robots:
        transforms[f"frame:{r}/odom"] = {"visible": True}
        transforms[f"frame:{r}/base_link"] = {"visible": True}
        shown[swarm.odom[r]] = {"visible": True, "type": "arrow", "color": swarm.color[r]}
    if swarm.leader is not None:
        shown[topics.qualified(swarm.leader, topics.REFERENCE)] = {
            "visible": True, "type": "arrow", "color": "#9e9e9e"}
    return {
        "foxglovePanelTitle": f"Swarm (frame {world}, TF tree from /tf)",
        "followTf": world, "followMode": "follow-pose",
        "cameraState": {"perspective": True, "distance": float(size), "phi": 35, "thetaOffset": 0,
                        "target": [0, 0, 0], "targetOffset": [0, 0, 0],
                        "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.01, "far": 5000},
        "scene": {"enableStats": False,
                  "transforms": {"showLabel": True, "labelSize": 0.08, "axisScale": 0.5}},
        "transforms": transforms,
        "topics": shown,
        "layers": {"grid-world": {"visible": True, "frameLocked": True, "label": "Grid",
                                  "instanceId": "grid-world", "layerId": "foxglove.Grid",
                                  "frameId": world, "size": size, "divisions": size,
                                  "lineWidth": 1, "color": "#248eff", "position": [0, 0, 0],
                                  "rotation": [0, 0, 0], "order": 1}},
    }


def _column(panels: list[str]) -> Any:
    """Panels stacked top to bottom, each the same height."""
    if len(panels) == 1:
        return panels[0]
    return {"direction": "column", "first": panels[0], "second": _column(panels[1:]),
            "splitPercentage": round(100 / len(panels), 1)}


def _layout(swarm: _Swarm, world: str) -> dict[str, Any]:
    configs: dict[str, Any] = {"3D!swarm": _three_d(swarm, world)}
    if swarm.followers:
        configs["Plot!formation_error"] = _plot("Formation error x_e, y_e [m]", "m", [
            _path(f"/{f}/{topics.FORMATION_ERROR}.vector.{axis}", f"{f} {axis}_e", swarm.color[f],
                  axis == "y") for f in swarm.followers for axis in "xy"])
    configs["Plot!slip_estimate"] = _plot("Slip estimate mu_hat left, right", "mu", [
        _path(f"/{r}/{topics.SLIP_ESTIMATE}.vector.{axis}", f"{r} mu {side}", swarm.color[r],
              side == "right") for r in swarm.robots for axis, side in (("x", "left"), ("y", "right"))])
    if swarm.followers and swarm.leader is not None:
        configs["Plot!leader_estimate"] = _plot("Leader x: its odometry, the followers' estimates [m]",
                                                "m", [
            _path(f"{swarm.odom[swarm.leader]}.pose.pose.position.x", f"{swarm.leader} x",
                  swarm.color[swarm.leader]),
            *(_path(f"/{f}/{topics.LEADER_ESTIMATE}.x", f"{f}'s estimate", swarm.color[f], True)
              for f in swarm.followers)])
    mapper = swarm.leader if swarm.leader is not None else swarm.robots[0]
    slip_map = topics.qualified(mapper, topics.SLIP_MAP)
    if swarm.slip_map:  # the latest map's known cells, in the order of their index
        configs["Plot!slip_map"] = _plot(f"{mapper}'s slip map: mu of each known cell (x: its place)",
                                         "mu", [
            _path(f"{slip_map}.cells[:].slip_{side}", f"mu {side}", swarm.color[mapper], side == "right")
            for side in ("left", "right")], x_axis="index")
    raw = (topics.qualified(swarm.followers[0], topics.LEADER_ESTIMATE) if swarm.followers
           else swarm.odom[swarm.robots[0]])
    configs["RawMessages!raw"] = _raw("Raw messages", raw)
    if swarm.slip_map:
        configs["RawMessages!slip_map"] = _raw(f"{mapper}'s slip map", slip_map)
    plots = [p for p in configs if p.startswith("Plot!")]
    raws = [p for p in configs if p.startswith("RawMessages!")]
    return {
        "configById": configs, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1, "messageOrder": "receiveTime"},
        "layout": {"direction": "row", "first": "3D!swarm",
                   "second": {"direction": "column", "first": _column(plots),
                              "second": _column(raws), "splitPercentage": 100 - 20 * len(raws)},
                   "splitPercentage": 55},
    }


def layout(topology: Topology, world: str = WORLD) -> dict[str, Any]:
    """The Foxglove layout (JSON-ready) of a run of ``topology``."""
    return _layout(_of_topology(topology), world)


def layout_topics(topology: Topology) -> set[str]:
    """Every topic a run of ``topology`` publishes that a layout may name."""
    return set(plan.recorded_topics(topology)) | {MARKERS_TOPIC}


def layout_of_bag(bag_dir: Path | str, world: str = WORLD) -> dict[str, Any]:
    """The layout of a recorded run: of the topology copy ``swarm run`` keeps in the bag, else of
    the robots its topics show (``/<robot>/slip_estimate``; the leader is the one with a
    reference or a tracking error; a slip map if a robot's ``slip_map`` is there)."""
    copy = Path(bag_dir) / TOPOLOGY_COPY
    if copy.is_file():
        return layout(topology_file.load(copy), world)
    names = bag_topics(bag_dir)
    robots = [t.split("/")[1] for t in names if t.endswith("/" + topics.SLIP_ESTIMATE)]
    leader = next((r for r in robots if topics.qualified(r, topics.REFERENCE) in names
                   or topics.qualified(r, topics.TRACKING_ERROR) in names), None)
    ordered = sorted(robots, key=lambda r: (r != leader, r))
    mapped = topics.SLIP_MAP_TYPE in names.values()
    return _layout(_Swarm(ordered, leader, {r: topics.qualified(r, topics.ODOM) for r in ordered},
                          1.0, mapped), world)


def write_layout(bag_dir: Path | str, out: Path | str) -> Path:
    """:func:`layout_of_bag` written to ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dump(layout_of_bag(bag_dir)))
    return out


def dump(layout_: dict[str, Any]) -> str:
    return json.dumps(layout_, indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m bringup_scripts.report.foxglove TOPOLOGY|BAG``: the layout on stdout."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m bringup_scripts.report.foxglove TOPOLOGY.yaml|BAG_DIR", file=sys.stderr)
        return 2
    target = Path(args[0])
    sys.stdout.write(dump(layout_of_bag(target) if target.is_dir() else
                          layout(topology_file.load(args[0]))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
