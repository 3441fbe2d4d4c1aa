"""The bringups' handshake on ``/swarm/bringups``: one message format, read by the supervisors
(bringup_scripts/bringup/handshake.py, which announce and wait) and by the host processes
(bringup_scripts/bringup/host.py, which check that the announced readers hear their writers).

Each bringup running part of a swarm (``--robots``) publishes a std_msgs/String holding JSON:
``{"topology", "name", "robots", "readers", "served"}`` (readers: topic -> how many subscriptions
that bringup has of it). Reliable and transient local, depth 1 per bringup: a late bringup hears
the earlier ones. The handshake itself is described in
:class:`bringup_scripts.bringup.handshake.Bringups`.
"""
from __future__ import annotations

import json
from typing import Any, NamedTuple


class Announcement(NamedTuple):
    name: str
    robots: frozenset[str]
    readers: dict[str, int]
    served: bool


def qos() -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def encode(topology: str, name: str, robots: list[str], readers: dict[str, int],
           served: bool) -> str:
    return json.dumps({"topology": topology, "name": name, "robots": robots, "readers": readers,
                       "served": served})


def decode(data: str, topology: str) -> Announcement | None:
    """The announcement in ``data`` if it is one of ``topology``'s; None for another swarm's or
    for anything malformed (someone else's use of the topic)."""
    try:
        said = json.loads(data)
        if said["topology"] != topology or not isinstance(said["robots"], list):
            return None
        return Announcement(str(said["name"]), frozenset(str(r) for r in said["robots"]),
                            {str(t): int(n) for t, n in said.get("readers", {}).items()},
                            bool(said.get("served")))
    except (ValueError, TypeError, KeyError, AttributeError):
        return None
