"""The handshake between the bringups of one swarm, each running some of its robots
(``swarm run --robots``): :class:`Bringups`. What they say is :mod:`announcements`'s format."""
from __future__ import annotations

import os
import time
from typing import Any

from bringup_scripts.bringup import announcements
from swarm_ros import topics

ANNOUNCE_PERIOD_S = 1.0  # a bringup repeats its announcement this often until the clock runs


class Bringups:
    """The bringups of one swarm, each running some of its robots (``--robots``), announce on
    ``/swarm/bringups`` (transient local, so a late bringup hears the earlier ones) as JSON in a
    std_msgs/String (bringup_scripts/bringup/announcements.py).

    - A bringup announces once it hears the whole swarm (its hosts are MATCHED and its recorder
      hears every topic), with ``readers``: how many subscriptions it has of each topic.
    - Each host of another bringup waits until its writers are matched to those readers too
      (host.SERVED): a reader matched to a writer does not mean the writer knows the reader,
      and over a slow link the other half took seconds, while the leader's messages were lost
      for the followers (seen: 3.8 s of missing leader data, 0.20 m of formation error).
    - Once all its hosts are SERVED, a bringup announces again with ``served`` true; the one that
      owns the clock starts it when every other robot is announced served.

    The announcement is repeated every ANNOUNCE_PERIOD_S until the clock runs: over the two-host
    link, a single one sent while the other side's reader had not matched our writer yet was at
    times never delivered (seen in 4 of 16 runs of tests/test_multi_host.py), although both are
    reliable and transient local."""

    def __init__(self, topology: str, name: str, robots: list[str], context: Any) -> None:
        import rclpy
        from std_msgs.msg import String

        self._string = String
        self.topology, self.name, self.own = topology, name, robots
        self.heard: dict[str, announcements.Announcement] = {}  # by bringup name
        self.announced, self.served, self._last = False, False, 0.0
        self._readers: dict[str, int] = {}
        self.node = rclpy.create_node(f"swarm_bringup_{os.getpid()}", context=context)
        self._pub = self.node.create_publisher(String, topics.BRINGUPS, announcements.qos())
        self.node.create_subscription(String, topics.BRINGUPS, self._heard, announcements.qos())

    def _heard(self, msg: Any) -> None:
        said = announcements.decode(msg.data, self.topology)
        if said is not None:
            self.heard[said.name] = said

    def served_robots(self) -> set[str]:
        """The robots of the bringups that announced they are served."""
        return set().union(*(a.robots for a in self.heard.values() if a.served))

    def repeat(self) -> None:
        if time.monotonic() - self._last >= ANNOUNCE_PERIOD_S:
            self.announce(self._readers, self.served)

    def announce(self, readers: dict[str, int], served: bool) -> None:
        self.announced, self.served, self._readers = True, served, readers
        self._last = time.monotonic()
        self._pub.publish(self._string(data=announcements.encode(
            self.topology, self.name, self.own, readers, served)))
