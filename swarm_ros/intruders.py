"""One publisher per input topic: who writes a robot's inputs, asked of the ROS graph (issue 26).

DDS-Security cannot run on the PyPI wheels (docs/security.md), so any process on the domain may
publish on any topic, and rclpy's message info does not say which writer sent a message. What
the graph does say is who the writers of a topic are: every input of a robot (its ``cmd_vel``,
its ``odom``, the ``leader_estimate`` of each neighbour it hears, the leader's ``reference``,
``/clock``) has exactly one in a swarm. :class:`PublisherWatch` keeps, per topic, the writer seen
alone (its owner: the first, and again after the owner is gone and one writer is left) and calls
every other writer an intruder, named by its node. The nodes poll it on a steady timer and hold
their robot in its safe mode while an input is intruded (docs/guide.md, "Safe modes"); the
supervisor polls the whole swarm's inputs and says each intrusion on stderr and ``/diagnostics``.

Not seen: a writer that is the owner itself (an intruder that took over a topic before its owner
started, which then looks like the intruder), and a writer under the owner's own node name: that
is how a restarted robot comes back (``--respawn``), while its killed process's writers linger in
the graph until their lease runs out, so a process that forges the owner's node name passes.
Nor is anything said while a topic has never had a writer alone: a process killed in the same
domain leaves such a ghost writer for its lease (seconds), and an intruder there first is not
told from the owner; the graph's later answers are, once one writer is left.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

POLL_PERIOD_S = 0.5  # how often the graph is asked (a steady clock: an intruded /clock too)
UNKNOWN = "_NODE_NAME_UNKNOWN_"  # rmw's name for a writer whose node is not discovered yet
UNNAMED_POLLS = 3  # polls a writer of no known node is waited for before it is said unnamed


class Writer(NamedTuple):
    """One publisher of a topic, as the graph shows it."""

    node: str  # the node's full name (namespace/name)
    gid: str  # its endpoint GID (unique per publisher)


class Change(NamedTuple):
    """An intrusion that began (``intruders`` named) or ended (``intruders`` empty)."""

    topic: str
    intruders: tuple[str, ...]

    def describe(self) -> str:
        if not self.intruders:
            return f"{self.topic}: the unexpected publisher is gone"
        return (f"{self.topic} has an unexpected publisher: node "
                f"{', '.join(self.intruders)}")


def writers(node: Any, topic: str) -> list[Writer]:
    """The publishers of ``topic`` from ``node``'s view of the graph."""
    out = []
    for info in node.get_publishers_info_by_topic(topic):
        space = info.node_namespace.rstrip("/")
        out.append(Writer(f"{space}/{info.node_name}", bytes(info.endpoint_gid).hex()))
    return out


class PublisherWatch:
    """Per watched topic, its owner and its intruders (pure: :meth:`update` takes the writers)."""

    def __init__(self, watched: Iterable[str]) -> None:
        self._owner: dict[str, Writer | None] = {t: None for t in watched}
        self.intruded: dict[str, tuple[str, ...]] = {}  # topic -> intruding nodes, while so
        self._waited: dict[str, int] = {}  # GIDs of writers not named by the graph yet: polls

    @property
    def topics(self) -> list[str]:
        return list(self._owner)

    def update(self, topic: str, now: Sequence[Writer]) -> Change | None:
        """Take the writers of ``topic`` seen now; the change of its intrusion, if any."""
        if len(now) == 1:
            self._owner[topic] = now[0]
        elif not now:
            self._owner[topic] = None  # the owner is gone: the next one alone is the owner
        owner = self._owner[topic]
        # a writer under the owner's node name is the owner restarted; before any writer was
        # seen alone there is no owner to tell an intruder from (module doc)
        others = [w for w in now if w.gid != owner.gid and w.node != owner.node
                  ] if owner is not None and len(now) > 1 else []
        # a writer whose node the graph does not know yet is waited for (UNNAMED_POLLS polls at
        # most: under load the graph names a new node a second or more later) before it is
        # said under the name it has
        unnamed = {w.gid for w in others
                   if UNKNOWN in w.node and self._waited.get(w.gid, 0) < UNNAMED_POLLS}
        for gid in unnamed:
            self._waited[gid] = self._waited.get(gid, 0) + 1
        strangers = tuple(sorted({w.node for w in others if w.gid not in unnamed}))
        before = self.intruded.get(topic, ())
        if strangers == before:
            return None
        if strangers:
            self.intruded[topic] = strangers
        else:
            self.intruded.pop(topic, None)
        return Change(topic, strangers)

    def poll(self, node: Any) -> list[Change]:
        """Ask the graph (through ``node``) for every watched topic; the changes."""
        changes = []
        for topic in self._owner:
            change = self.update(topic, writers(node, topic))
            if change is not None:
                changes.append(change)
        return changes


class Guard:
    """A node's watch of its own inputs: polls the graph every :data:`POLL_PERIOD_S` of steady
    time, says each change (an error when one begins), and tells whether an input is intruded
    now (:attr:`active`): the node's safe mode."""

    def __init__(self, node: Any, inputs: Iterable[str], meaning: str = "safe mode until it is gone",
                 ending: str = "leaving safe mode") -> None:
        from rclpy.clock import Clock, ClockType

        self._node = node
        self._meaning, self._ending = meaning, ending
        self.names = {t: node.resolve_topic_name(t) for t in inputs}
        self.watch = PublisherWatch(self.names.values())
        self.timer = node.create_timer(POLL_PERIOD_S, self.poll,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def active(self) -> bool:
        return bool(self.watch.intruded)

    def intruded(self, topic: str) -> bool:
        """Whether ``topic`` (as given to the guard) has an intruder now."""
        return self.names[topic] in self.watch.intruded

    def poll(self) -> None:
        for change in self.watch.poll(self._node):
            log = self._node.get_logger()
            if change.intruders:
                log.error(f"{change.describe()}: {self._meaning}")
            else:
                log.info(f"{change.describe()}: {self._ending}")
