"""A controller's slip map on the graph (issue 28; the law: :mod:`formation_core.slipmap`).

:class:`MapTopics` holds the robot's map state, gives a step its :class:`MapInputs` after
merging the in-neighbours' maps that are due, and publishes the map
(``swarm_interfaces/SlipMap`` on ``/<robot>/slip_map``) at the first step of each map period.
It hears ``/<j>/slip_map`` of each in-neighbour j (``slip_map_neighbours``: the topology's
edges, the robots whose estimates the observer hears) and nothing else: no global topic.

A neighbour's map is merged at the robot's first step at or after its stamp plus
``slip_map_latency_s``, in the order of the neighbours' list, so that a lockstep run (whose maps
have all arrived by then) is the model's, tick for tick; one that arrives later is merged at the
next step. A map on another grid, with a stamp ahead of the clock, or with a malformed or absurd
cell (:func:`formation_core.slipmap.cells_problem`) is ignored, said (throttled) and counted on
``refused_maps`` (x: maps refused so far), like a refused estimate. A map from a writer that is
not the neighbour's (a second publisher on its topic, :mod:`swarm_ros.intruders`) is ignored
while the intruder is there.

``slip_map_file`` starts the map from a saved one (``swarm run --slip-map FILE``; the file's
format: :func:`load`).
"""
from __future__ import annotations

import heapq
import json
import math
import struct
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.qos import QoSProfile
from swarm_interfaces.msg import SlipMap as SlipMapMsg
from swarm_interfaces.msg import SlipMapCell

from formation_core import slipmap
from formation_core.slipmap import Cells, MapGrid, MapState, SlipMap
from formation_core.steps import ControllerStep, MapInputs
from swarm_ros import convert, intruders, params, refusals, topics
from swarm_ros.cdr import _HEADER, _TIME, CdrError, _align8, _fallback, _head, _plain, _string
from swarm_ros.runtime import Throttle

FORMAT = "swarm slip map 1"
FRAME = "world"


class MapFileError(ValueError):
    """A saved slip map that cannot be read (one line)."""


def to_message(m: SlipMap, grid: MapGrid, t_ns: int, frame: str = FRAME) -> SlipMapMsg:
    """The map of one robot (C, 2) as a message stamped ``t_ns`` (the nodes write the same as
    raw CDR: :func:`encode`)."""
    cells = slipmap.cells_of(m)
    msg = SlipMapMsg()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), convert.NS_PER_S)
    msg.header.frame_id = frame
    msg.cell_m, msg.x_min, msg.y_min = grid.cell_m, grid.x_m[0], grid.y_m[0]
    msg.columns, msg.rows = grid.columns, grid.rows
    x, y = grid.centre(cells.index)
    msg.cells = [SlipMapCell(index=int(c), x=float(cx), y=float(cy), slip_left=float(s[0]),
                             slip_right=float(s[1]), variance_left=float(v[0]),
                             variance_right=float(v[1]), measured_left_s=float(m[0]),
                             measured_right_s=float(m[1]))
                 for c, cx, cy, s, v, m in zip(cells.index, np.atleast_1d(x), np.atleast_1d(y),
                                               cells.slip, cells.variance, cells.stamp,
                                               strict=True)]
    return msg


# -- raw CDR: a map is built and read as arrays, not as a message object per cell ----------------
# swarm_interfaces/SlipMap: Header, 3 float64, 2 uint32, then the cells: a uint32 count and, per
# cell, uint32 index and 8 float64 (the first float64 8-aligned from the payload's start: every
# cell is 72 bytes but the first, which is 68 where its index falls on 4 mod 8)
_CELL = np.dtype([("index", "<u4"), ("pad", "<u4"), ("x", "<f8"), ("y", "<f8"),
                  ("slip_left", "<f8"), ("slip_right", "<f8"), ("variance_left", "<f8"),
                  ("variance_right", "<f8"), ("measured_left_s", "<f8"),
                  ("measured_right_s", "<f8")])
_GRID = struct.Struct("<3d2II")  # cell_m, x_min, y_min, columns, rows, the cells' count


class MapData(NamedTuple):
    """A decoded SlipMap: its stamp [ns], frame, grid and cells."""

    stamp_ns: int
    frame_id: str
    cell_m: float
    x_min: float
    y_min: float
    columns: int
    rows: int
    cells: Cells


def encode(m: SlipMap, grid: MapGrid, t_ns: int, frame: str = FRAME) -> bytes:
    """``serialize_message(to_message(m, grid, t_ns, frame))``, from the arrays."""
    cells = slipmap.cells_of(m)
    x, y = grid.centre(cells.index)
    rows = np.zeros(len(cells.index), dtype=_CELL)
    rows["index"], rows["x"], rows["y"] = cells.index, x, y
    for k, side in enumerate(("left", "right")):
        rows[f"slip_{side}"] = cells.slip[:, k]
        rows[f"variance_{side}"] = cells.variance[:, k]
        rows[f"measured_{side}_s"] = cells.stamp[:, k]
    sec, nanosec = divmod(int(t_ns), convert.NS_PER_S)
    head = _HEADER + _TIME.pack(sec, nanosec)
    frame_bytes, end = _string(frame, len(head))
    pad = bytes(_align8(end) - end)
    body = _GRID.pack(grid.cell_m, grid.x_m[0], grid.y_m[0], grid.columns, grid.rows,
                      len(rows))
    raw = rows.tobytes()
    if len(rows) and (_align8(end) + len(body) - 4) % 8 == 4:  # the first index on 4 mod 8
        raw = raw[:4] + raw[8:]
    return head + frame_bytes + pad + body + raw


def decode(data: bytes) -> MapData:
    """What :func:`encode` (or rclpy) wrote; CdrError if it is not a SlipMap."""
    if not _plain(data):
        msg = _fallback(data, "swarm_interfaces/msg/SlipMap")
        return MapData(convert.stamp_ns(msg.header.stamp), msg.header.frame_id, msg.cell_m,
                       msg.x_min, msg.y_min, msg.columns, msg.rows, cells_of_message(msg))
    try:
        sec, nanosec, frame, end = _head(data)
        start = _align8(end)
        cell_m, x_min, y_min, columns, rows, count = _GRID.unpack_from(data, start)
    except struct.error:
        raise CdrError(f"truncated slip map ({len(data)} bytes)") from None
    first = start + _GRID.size
    raw = bytes(data[first:])
    if count and (first - 4) % 8 == 4:
        raw = raw[:4] + bytes(4) + raw[4:]
    if len(raw) != count * _CELL.itemsize:
        raise CdrError(f"slip map of {count} cells in {len(data)} bytes")
    cells = np.frombuffer(raw, dtype=_CELL)
    pair = (lambda a, b: np.stack([cells[a], cells[b]], axis=-1).astype(float))
    return MapData(sec * convert.NS_PER_S + nanosec, frame, cell_m, x_min, y_min, columns, rows,
                   Cells(cells["index"].astype(np.int64), pair("slip_left", "slip_right"),
                         pair("variance_left", "variance_right"),
                         pair("measured_left_s", "measured_right_s")))


def grid_problem(msg: Any, grid: MapGrid) -> str | None:
    """Why a map message is not on ``grid`` (None: it is)."""
    theirs = (float(msg.cell_m), float(msg.x_min), float(msg.y_min), int(msg.columns), int(msg.rows))
    mine = (grid.cell_m, grid.x_m[0], grid.y_m[0], grid.columns, grid.rows)
    if not all(math.isclose(a, b, rel_tol=0.0, abs_tol=1e-9) for a, b in zip(theirs, mine, strict=True)):
        return (f"its grid (cell {theirs[0]:g} m from ({theirs[1]:g}, {theirs[2]:g}), "
                f"{theirs[3]} x {theirs[4]}) is not this robot's "
                f"(cell {mine[0]:g} m from ({mine[1]:g}, {mine[2]:g}), {mine[3]} x {mine[4]})")
    return None


def cells_of_message(msg: Any) -> Cells:
    """The cells of a map message as arrays (checked by :func:`formation_core.slipmap.cells_problem`)."""
    rows = msg.cells

    def pair(left: str, right: str) -> np.ndarray:
        return np.array([[getattr(c, left), getattr(c, right)] for c in rows],
                        dtype=float).reshape(len(rows), 2)

    return Cells(np.array([c.index for c in rows], dtype=np.int64),
                 pair("slip_left", "slip_right"), pair("variance_left", "variance_right"),
                 pair("measured_left_s", "measured_right_s"))


def save(path: str | Path, m: SlipMap, grid: MapGrid, t_s: float) -> int:
    """Write ``m`` (C, 2) to ``path`` as a saved map (JSON: the grid, and per known cell its
    centre, slip, variance and age at ``t_s``); returns the number of cells."""
    cells = slipmap.cells_of(m)
    x, y = grid.centre(cells.index)
    rows = []
    for k, index in enumerate(cells.index):
        known = np.isfinite(cells.variance[k])
        rows.append({"cell": int(index), "x": float(np.atleast_1d(x)[k]),
                     "y": float(np.atleast_1d(y)[k]),
                     "slip": [float(v) if ok else None for v, ok in zip(cells.slip[k], known, strict=True)],
                     "variance": [float(v) if ok else None
                                  for v, ok in zip(cells.variance[k], known, strict=True)],
                     "age_s": [float(t_s - v) if ok else None
                               for v, ok in zip(cells.stamp[k], known, strict=True)]})
    data = {"format": FORMAT, "cell_m": grid.cell_m, "x": list(grid.x_m), "y": list(grid.y_m),
            "cells": rows}
    Path(path).write_text(json.dumps(data, indent=1) + "\n")
    return len(rows)


def _saved(path: str | Path) -> tuple[dict[str, Any], MapGrid]:
    """A saved map's data and grid; MapFileError (one line) if it is none."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise MapFileError(f"{path}: cannot read a slip map: {error}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else None
        raise MapFileError(f"{path}: not a slip map (format {found!r}, expected {FORMAT!r})")
    try:
        return data, MapGrid(float(data["cell_m"]), tuple(data["x"]), tuple(data["y"]))  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError) as error:
        raise MapFileError(f"{path}: a malformed slip map: {type(error).__name__}: {error}") from None


def file_grid(path: str | Path) -> MapGrid:
    """The grid of the saved map at ``path``; MapFileError (one line) if it is none."""
    return _saved(path)[1]


def load(path: str | Path, grid: MapGrid, bounds: tuple[float, float]) -> SlipMap:
    """The saved map at ``path`` (:func:`save`) as a map on ``grid``, its cells measured their age
    before t = 0; MapFileError (one line) if it cannot be read, is on another grid or is absurd."""
    data, theirs = _saved(path)
    try:
        if not grid.same(theirs):
            raise MapFileError(
                f"{path}: its grid (cell {theirs.cell_m:g} m, x {list(theirs.x_m)}, "
                f"y {list(theirs.y_m)}) is not the topology's slip_map (cell {grid.cell_m:g} m, "
                f"x {list(grid.x_m)}, y {list(grid.y_m)})")
        rows = data["cells"]

        def column(key: str, unknown: float) -> np.ndarray:
            return np.array([[unknown if v is None else float(v) for v in row[key]]
                             for row in rows], dtype=float).reshape(len(rows), 2)

        variance = column("variance", math.inf)
        cells = Cells(np.array([int(row["cell"]) for row in rows], dtype=np.int64),
                      column("slip", 1.0), variance,
                      np.where(np.isfinite(variance), -column("age_s", 0.0), -math.inf))
    except MapFileError:
        raise
    except (KeyError, TypeError, ValueError) as error:
        raise MapFileError(f"{path}: a malformed slip map: {type(error).__name__}: {error}") from None
    problem = slipmap.cells_problem(cells, grid, bounds, 0.0)
    if problem is not None:
        raise MapFileError(f"{path}: {problem}")
    return slipmap.map_of(cells, grid)


class MapTopics:
    """A controller's slip map: state, neighbours' maps, publication (module doc)."""

    def __init__(self, node: Any, p: dict, grid: MapGrid, bounds: tuple[float, float],
                 qos: QoSProfile) -> None:
        self.grid = grid
        self._bounds = bounds
        self._node = node
        known = None
        if str(p["slip_map_file"]):
            known = load(str(p["slip_map_file"]), grid, bounds)
        self.state: MapState = slipmap.first_state(grid, known)
        self.neighbours = [str(n).strip() for n in p["slip_map_neighbours"] if str(n).strip()]
        self._order = {j: k for k, j in enumerate(self.neighbours)}
        self._pending: list[tuple[float, int, int, SlipMap]] = []  # (due, source, seq, map)
        self._seq = 0
        self._last_s = -math.inf  # when this robot last published
        self._pub = node.create_publisher(SlipMapMsg, topics.SLIP_MAP, qos)
        self._refuse = Throttle(node.get_logger().warning)
        self._counts = refusals.Counts(node, topics.REFUSED_MAPS, qos)
        for j in self.neighbours:
            node.create_subscription(SlipMapMsg, topics.qualified(j, topics.SLIP_MAP),
                                     partial(self._on_map, j), qos, raw=True)
        self._guard = intruders.Guard(node, [topics.qualified(j, topics.SLIP_MAP)
                                             for j in self.neighbours],
                                      "its maps ignored until it is gone", "maps taken again")

    @property
    def refused(self) -> int:
        return self._refuse.count

    def _on_map(self, name: str, data: bytes) -> None:
        topic = topics.qualified(name, topics.SLIP_MAP)
        if self._guard.intruded(topic):
            return
        try:
            msg = decode(data)
        except CdrError as error:
            self._refuse(f"refusing a malformed slip map from {name}: {error}")
            return
        now_ns = self._node.get_clock().now().nanoseconds
        sec, nanosec = divmod(msg.stamp_ns, convert.NS_PER_S)
        stamp_s = msg.stamp_ns / convert.NS_PER_S
        problem = (convert.stamp_problem(Time(sec=sec, nanosec=nanosec), now_ns)
                   or grid_problem(msg, self.grid)
                   or slipmap.cells_problem(msg.cells, self.grid, self._bounds, stamp_s))
        if problem is not None:
            self._refuse(f"refusing {name}'s slip map stamped {stamp_s:.3f} s: {problem}")
            return
        due = stamp_s + self.grid.latency_s
        heapq.heappush(self._pending, (due, self._order[name], self._seq,
                                       slipmap.map_of(msg.cells, self.grid)))
        self._seq += 1

    def inputs(self, t_s: float, lead_s: float) -> MapInputs:
        """The step's map inputs at ``t_s``, after merging every neighbour's map that is due."""
        while self._pending and slipmap.due(self._pending[0][0] - self.grid.latency_s, t_s,
                                            self.grid):
            _, _, _, theirs = heapq.heappop(self._pending)
            self.state = slipmap.merge_into(self.state, theirs, t_s, self.grid.drift_per_s)
        return MapInputs(self.state, self.grid, t_s, lead_s, self._bounds)

    def after(self, step: ControllerStep, t_ns: int) -> None:
        """Keep the step's map, publish it at the first step of a map period, and the count of
        refused maps if it rose."""
        if step.slip_map is not None:
            self.state = step.slip_map
        t_s = t_ns / convert.NS_PER_S
        if slipmap.publishes(self._last_s, t_s, self.grid):
            self.state = slipmap.settle(self.state, t_s, self.grid, bounds=self._bounds)
            self._pub.publish(encode(self.state.map, self.grid, t_ns))
            self._last_s = t_s
        self._counts.publish(t_ns, (self._refuse.count,))


def for_controller(node: Any, p: dict, identifies: bool, bounds: tuple[float, float],
                   qos: QoSProfile) -> MapTopics | None:
    """A controller's :class:`MapTopics`, or None without a map (``slip_map_cell_m`` 0). The map
    is built from the slip identifier's evidence: without one (``identification_gain`` 0) the
    robot keeps none, and says so. A saved map that cannot be read is said, and the robot starts
    from an empty map (``swarm run`` checks the file before it starts anything)."""
    grid = params.map_grid(p)
    if grid is None:
        return None
    if not identifies:
        node.get_logger().warning("no slip map: it is built from the slip identifier's "
                                  "evidence, and identification_gain is 0")
        return None
    try:
        return MapTopics(node, p, grid, bounds, qos)
    except MapFileError as error:
        node.get_logger().error(f"{error}: starting from an empty slip map")
        return MapTopics(node, {**p, "slip_map_file": ""}, grid, bounds, qos)
