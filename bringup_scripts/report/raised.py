"""What a run raised: every warning and error on ``/diagnostics`` and ``/rosout``, from its bag.

``swarm report`` lists them (``warnings`` in ``--json``). A status that lasts (the live
diagnostics of :mod:`swarm_ros.diagnostics` say it once a second) is one entry, from the first
array that says it to the last one in a row (``t_s``, ``until_s``, ``count``); a log line is an
entry of its own. ``/diagnostics`` entries are timed by their header stamps, ``/rosout`` ones by
their log time (a node stamps its log with the wall clock; ``swarm run`` logs at simulated time).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from bringup_scripts.bags.reader import bag_topics, read_messages
from swarm_ros import topics
from swarm_ros.diagnostics import LEVEL_NAMES, OK

ROSOUT = "/rosout"
ROSOUT_WARN = 30  # rcl_interfaces/msg/Log: DEBUG 10, INFO 20, WARN 30, ERROR 40, FATAL 50
ROSOUT_LEVELS = {30: "WARN", 40: "ERROR", 50: "FATAL"}


def raised(bag_dir: Path | str) -> list[dict[str, Any]]:
    """Every warning and error of the bag, in time order: ``{"source", "level", "name",
    "robot", "message", "t_s", "until_s", "count"}`` (see the module doc)."""
    present = bag_topics(bag_dir)
    wanted = [t for t in (topics.DIAGNOSTICS, ROSOUT) if t in present]
    if not wanted:
        return []
    out: list[dict[str, Any]] = []
    lasting: dict[str, dict[str, Any]] = {}  # status name -> its entry while it lasts
    seen: set[tuple[int, str, int, str]] = set()  # the same array from two publishers: once
    for m in read_messages(bag_dir, wanted):
        if m.topic == ROSOUT:
            log = m.message
            if log.level >= ROSOUT_WARN:
                t_s = m.log_time_ns / 1e9
                out.append(_entry(ROSOUT, ROSOUT_LEVELS.get(log.level, str(log.level)), log.name,
                                  log.name.split(".")[0] if "." in log.name else "", log.msg,
                                  t_s))
            continue
        stamp = m.message.header.stamp
        t_s = stamp.sec + stamp.nanosec * 1e-9
        for status in m.message.status:
            key = (stamp.sec * 1_000_000_000 + stamp.nanosec, status.name, status.level,
                   status.message)
            if key in seen:
                continue
            seen.add(key)
            going = lasting.get(status.name)
            if status.level == OK:
                lasting.pop(status.name, None)
                continue
            if going is not None and going["message"] == status.message and \
                    going["level"] == _level(status.level):
                going["until_s"], going["count"] = t_s, going["count"] + 1
                continue
            entry = _entry(topics.DIAGNOSTICS, _level(status.level), status.name,
                           status.hardware_id, status.message, t_s)
            lasting[status.name] = entry
            out.append(entry)
    return sorted(out, key=lambda e: e["t_s"])


def _level(level: int) -> str:
    return LEVEL_NAMES.get(int(level), str(int(level)))


def _entry(source: str, level: str, name: str, robot: str, message: str,
           t_s: float) -> dict[str, Any]:
    return {"source": source, "level": level, "name": name, "robot": robot, "message": message,
            "t_s": t_s, "until_s": t_s, "count": 1}


def describe(entry: dict[str, Any]) -> str:
    """One line of ``swarm report``'s text for an entry."""
    when = f"t = {entry['t_s']:.2f} s" if entry["count"] == 1 else \
        f"t = {entry['t_s']:.2f}-{entry['until_s']:.2f} s ({entry['count']} times)"
    who = entry["robot"] if entry["source"] == topics.DIAGNOSTICS and entry["robot"] \
        else entry["name"]
    return f"{entry['level'].lower()} ({entry['source']}) at {when}: {who}: {entry['message']}"
