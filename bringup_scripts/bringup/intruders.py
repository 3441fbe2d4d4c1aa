"""The swarm's inputs watched for unexpected publishers by the run itself (issue 26, item 2).

Each robot's nodes hold it in its safe mode while one of their own inputs has a second writer
(:class:`swarm_ros.intruders.Guard`); the supervisor watches every input of the swarm the same way
(:class:`swarm_ros.intruders.PublisherWatch`) and says each intrusion once, on stderr and as an
ERROR on ``/diagnostics`` in the bag, naming the topic, the intruding node and the robots it
holds still; and again when it is gone.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from bringup_scripts.bringup.progress import ERROR, OK
from formation_core.topology import Role, Topology
from swarm_ros import topics
from swarm_ros.intruders import POLL_PERIOD_S, PublisherWatch

INTRUDER_STATUS = "swarm: intruder"  # DiagnosticStatus.name of an unexpected publisher


def watched_inputs(topology: Topology, robots: set[str] | None = None) -> dict[str, tuple[str, ...]]:
    """Every input topic of the swarm (of ``robots`` when given), with the robots an intruder
    on it holds still: a plant's commands, a controller's odometry (the leader's: its pinned
    followers' observers too), an estimate (its follower and every observer that hears it), the
    leader's reference, ``/clock`` (everyone), and a robot's slip map (the robots that merge it:
    they ignore its maps meanwhile, and nobody holds still)."""
    out: dict[str, list[str]] = {}
    names = [r.name for r in topology.robots if robots is None or r.name in robots]
    leader = topology.leader.name
    pinned = [r.name for r in topology.followers if topology.pinned(r.name)]
    for r in topology.robots:
        if r.name not in names:
            continue
        out.setdefault(r.topic(topics.CMD_VEL), []).append(r.name)
        out.setdefault(r.topic(topics.ODOM), []).extend(
            [r.name, *pinned] if r.name == leader else [r.name])
        if r.role is Role.LEADER and r.reference is not None:
            out.setdefault(topics.qualified(r.name, topics.REFERENCE), []).append(r.name)
        if r.role is Role.FOLLOWER:
            out.setdefault(topics.qualified(r.name, topics.LEADER_ESTIMATE), []).extend(
                [r.name, *topology.out_neighbours.get(r.name, ())])
        if topology.slip_map is not None:  # a robot's map: who merges it (nobody holds still)
            out.setdefault(topics.qualified(r.name, topics.SLIP_MAP), []).extend(
                [r.name, *(i for j, i in topology.edges if j == r.name)])
    out[topics.CLOCK] = names
    return {t: tuple(dict.fromkeys(rs)) for t, rs in out.items()}


def what_it_does(topic: str, robots: tuple[str, ...]) -> str:
    """What the robots an intruder on ``topic`` affects do about it (docs/guide.md, "Safe
    modes"): a robot's own input holds it still; an observer that hears the topic drops that
    source from its sums (its follower holds still only if no other source is left); a /clock
    tick that goes back is refused by every node."""
    if topic == topics.CLOCK:
        return "every robot refuses its ticks that go back"
    owner, hearers = robots[0], robots[1:]
    if topic.endswith("/" + topics.SLIP_MAP):
        return (f"{owner}'s slip maps ignored by {', '.join(hearers) or 'nobody'} until it is "
                "gone (no robot holds still)")
    if not hearers:
        return f"holding {owner} still until it is gone"
    return (f"holding {owner} still, and out of the sums of {', '.join(hearers)}'s "
            f"observer{'s' if len(hearers) > 1 else ''}, until it is gone")


class IntruderReport:
    """Polls the graph for the swarm's inputs every :data:`POLL_PERIOD_S` and hands each change
    to ``say(INTRUDER_STATUS, robots, text, values, level)``: an ERROR when an intrusion begins,
    OK when it ends (the supervisor's ``_degrade``)."""

    def __init__(self, topology: Topology, robots: set[str] | None,
                 say: Callable[[str, str, str, dict[str, str], int], None]) -> None:
        self.inputs = watched_inputs(topology, robots)
        self.watch = PublisherWatch(self.inputs)
        self._say = say
        self._next = 0.0

    def poll(self, node: Any, now_s: float) -> None:
        """Ask the graph if the last poll is :data:`POLL_PERIOD_S` old (``now_s``: steady)."""
        if now_s < self._next:
            return
        self._next = now_s + POLL_PERIOD_S
        for change in self.watch.poll(node):
            held = self.inputs[change.topic]
            who = ", ".join(held)
            if change.intruders:
                text = f"swarm: error: {change.describe()} ({what_it_does(change.topic, held)})"
            else:
                text = f"swarm: {change.describe()}: {who} back"
            self._say(INTRUDER_STATUS, ",".join(held), text,
                      {"topic": change.topic, "intruders": ",".join(change.intruders)},
                      ERROR if change.intruders else OK)
