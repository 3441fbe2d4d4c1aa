"""Publish to DDS only what some DDS reader reads (issue 27 item 2).

In a default run of triangle.yaml 29 of the 36 topics have no DDS reader at all: the recorder
hears the hosts through their taps (:mod:`swarm_ros.tap`) and a robot's own nodes hear each
other through in-process links (:mod:`swarm_ros.local_links`). A DDS write with no matched
reader reaches nobody, yet rclpy and Fast DDS still spend several microseconds on it (5.4 us
for an odometry here, against 0.46 us to ask the writer how many readers it has). ROS 2 drivers
skip their costly topics the same way (``get_subscription_count() > 0``).

A :class:`ReaderGate` wraps the DDS write of every publisher of a process's nodes: the write
happens only while the writer has a matched reader. The counts are read once a tick
(:meth:`ReaderGate.refresh`, called by the clock hub before the tick's first handler), so a
reader that appears (``ros2 topic echo``, Foxglove, another bringup's recorder, a replay) gets
the messages from the next tick on, and one that matched in the middle of a tick gets the rest
of that tick's messages from the next one: DDS would not have delivered a message to a reader
not yet matched either (the topics are volatile: no late joiner is owed history). Before the
first tick every write goes to DDS, as without the gate.

The gate sits under the in-process links and the tap: the links' readers and the recorder's
tap get every message, whatever the gate says (the bag holds the same bytes, tested in
``tests/test_lockstep.py``). ``swarm run --publish-unread`` (host ``--publish-unread``) leaves
every write to DDS.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

def _rclpy_publish() -> Any:
    try:
        from rclpy.publisher import Publisher
    except ImportError:  # no rclpy (the unit tests' fakes)
        return None
    return Publisher.publish


NOT_GATED = frozenset({"/parameter_events", "/rosout"})  # rclpy's own, written rarely


class _Gated:
    """One publisher's gated write: its writer's reader count as of the last refresh."""

    __slots__ = ("count", "handle", "publish", "topic")

    def __init__(self, pub: Any) -> None:
        self.topic = pub.topic_name
        self.handle = pub.handle
        self.publish: Callable[[Any], None] = pub.publish
        self.count = 1  # until the first refresh: everything goes out, as without a gate


class ReaderGate:
    """The gated publishers of one process (module docstring)."""

    def __init__(self) -> None:
        self._gated: list[_Gated] = []
        self._counts: list[tuple[_Gated, Callable[[], int]]] = []  # bound once: read each tick
        self.skipped = 0  # writes not made: no reader at the time
        self.written = 0

    @property
    def unread(self) -> list[str]:
        """The topics whose writers had no reader at the last refresh."""
        return sorted({g.topic for g in self._gated if g.count == 0})

    def connect(self, nodes: Iterable[Any]) -> int:
        """Gate every publisher of ``nodes`` (before the links and the tap wrap them); returns
        how many."""
        for node in nodes:
            for pub in node.publishers:
                if pub.topic_name in NOT_GATED:
                    continue
                gated = _Gated(pub)
                self._gated.append(gated)
                self._counts.append((gated, gated.handle.get_subscription_count))
                pub.publish = self._publisher(gated)
        return len(self._gated)

    def _publisher(self, gated: _Gated) -> Callable[[Any], None]:
        publish = gated.publish
        # raw CDR straight to the writer when nothing else wraps rclpy's own publish (which
        # checks the type and takes the handle's lock: 5.0 us a write here against 2.6)
        own = getattr(publish, "__func__", None) is _rclpy_publish()
        raw = gated.handle.publish_raw if own else None

        def gated_publish(msg: Any) -> None:
            if not gated.count:
                self.skipped += 1
                return
            self.written += 1
            if raw is not None and type(msg) is bytes:
                raw(msg)
            else:
                publish(msg)

        return gated_publish

    def refresh(self) -> None:
        """Read every gated writer's matched reader count (once a tick)."""
        for gated, count in self._counts:
            gated.count = count()
