"""Lockstep's barrier: which controllers have answered which tick (:class:`Barrier`), what the
supervisor's clock waits for before it publishes the next one.

A robot on an external driver is *provisional* until its controllers first answer: the driver
publishes when it publishes (a sim-time timer first fires one period after t = 0, a plant
stepped by its commands may publish later still), so the clock does not wait for an answer the
driver will never prompt. At each tick before the first answer the clock waits for the driver's
odometry of that tick for at most ``first_odometry_s`` (wall time); once one has come it waits
for the answer to it, and from the first answer on the robot is waited for at every tick like
any other (docs/drivers.md, "Lockstep")."""
from __future__ import annotations

from collections.abc import Callable

from bringup_scripts.bringup.options import READY_TIMEOUT_S
from swarm_ros import cdr, convert


class Barrier:
    """Lockstep bookkeeping: the latest stamp each controller has answered (``slip_estimate`` is
    published, stamped with the odometry's time, on every answer)."""

    def __init__(self, answer_topics: list[str], ready_timeout_s: float = READY_TIMEOUT_S,
                 provisional: dict[str, str] | None = None) -> None:
        self.ready_timeout_s = ready_timeout_s  # how long a restarted host may take (said)
        # an external robot's answer topic -> its driver's odometry topic, until it answers
        self._provisional = {t: o for t, o in (provisional or {}).items() if t in answer_topics}
        self._odometry_ns = {o: -1 for o in self._provisional.values()}  # latest driver stamps
        self._latest = {t: -1 for t in answer_topics if t not in self._provisional}
        self.answers = frozenset(answer_topics)
        self._given_up: set[str] = set()
        # a restarted host's topics are waited for at every tick from its first one on, until
        # they answer one tick together: host name -> (topics, first tick, until which wall time)
        self._rejoin: dict[str, tuple[list[str], int, float]] = {}
        self._rejoin_since: dict[str, int] = {}  # topic -> the first tick it is waited for at
        self._accept: dict[str, Callable[[bytes], bool]] = {}  # ... and which messages count
        self._excused: dict[str, int] = {}  # topic -> a tick it is not waited for at

    @property
    def rejoining(self) -> bool:
        return bool(self._rejoin)

    def rejoin(self, name: str, answer_topics: list[str], since_ns: int, until_wall: float,
               accept: dict[str, Callable[[bytes], bool]] | None = None) -> None:
        """Wait again for a restarted host's ``answer_topics`` (more than answers, too: a
        follower's leader estimate, of which ``accept`` counts only a real estimate) from tick
        ``since_ns`` on, until each has answered (:meth:`rejoined`) or the wall clock passes
        ``until_wall``."""
        if name in self._rejoin:
            return
        for t in answer_topics:
            self._latest.setdefault(t, -1)
            self._given_up.discard(t)
            self._rejoin_since[t] = since_ns
        self._accept.update(accept or {})
        self._rejoin[name] = (answer_topics, since_ns, until_wall)

    def rejoined(self, now_wall: float) -> list[str]:
        """End the rejoins that are complete (each topic has answered a tick since the restart;
        from then on the barrier waits for them at every tick) or out of time; returns what to
        say about each."""
        said = []
        for name, (names, since_ns, until) in list(self._rejoin.items()):
            late = [t for t in names if self._latest[t] < since_ns]
            if late and now_wall <= until:
                continue
            del self._rejoin[name]
            back_ns = min(self._latest[t] for t in names)
            for t in names:
                del self._rejoin_since[t]
                self._accept.pop(t, None)
                if t not in self.answers:
                    del self._latest[t]
            self._given_up.update(t for t in late if t in self.answers)
            said.append(f"{name} answers in full again at t = {back_ns / 1e9:.2f} s" if not late
                        else f"{name} came up, but {', '.join(late)} did not answer within "
                             f"{self.ready_timeout_s:.0f} s: the clock no longer waits for it")
        return said

    def _waited(self, t: str, now_ns: int, rejoining: bool) -> bool:
        if t in self._given_up:
            return False
        since = self._rejoin_since.get(t)
        return since is None or (rejoining and now_ns >= since)

    @property
    def provisional(self) -> list[str]:
        """The external robots' answer topics that have not answered yet."""
        return list(self._provisional)

    def driver_heard(self, odometry_topic: str, stamp_ns: int) -> None:
        """Note a provisional robot's driver odometry (stamp only)."""
        if stamp_ns > self._odometry_ns.get(odometry_topic, stamp_ns):
            self._odometry_ns[odometry_topic] = stamp_ns

    def first_answers_due(self, now_ns: int) -> tuple[list[str], list[str]]:
        """Provisional robots at tick ``now_ns``: (those whose driver's odometry of the tick has
        come, so that their answer is due; those whose driver has sent none of it yet)."""
        due, quiet = [], []
        for t, odom in self._provisional.items():
            (due if self._odometry_ns[odom] >= now_ns else quiet).append(t)
        return due, quiet

    def first_answers_in(self, now_ns: int, waited_s: float, odometry_s: float,
                         answer_s: float) -> bool:
        """Whether the provisional robots let the clock move on from tick ``now_ns``, the tick
        having gone out ``waited_s`` ago: one whose driver sent the tick's odometry is waited for
        ``answer_s``, one whose driver sent none ``odometry_s``."""
        if not self._provisional:
            return True
        due, quiet = self.first_answers_due(now_ns)
        return waited_s > (answer_s if due else odometry_s if quiet else 0.0)

    def heard(self, topic: str, data: bytes) -> bool:
        """Note an answer; True when ``topic`` is one of the controllers' answer topics."""
        if topic in self._provisional:  # its first answer: from now on it is waited for
            if convert.raw_stamp_ns(data) is None:
                return False
            del self._provisional[topic]
            self._latest[topic] = -1
        stamp = convert.raw_stamp_ns(data) if topic in self._latest else None
        if stamp is None:
            return False
        accept = self._accept.get(topic)
        if accept is not None and not accept(data):
            return True  # a rejoining robot's message that does not count yet
        if stamp > self._latest[topic]:
            self._latest[topic] = stamp
            self._given_up.discard(topic)  # it answers again: wait for it again
        return True

    def answered(self, now_ns: int, rejoining: bool = True) -> bool:
        """Whether every controller waited for has answered ``now_ns`` (without ``rejoining``:
        apart from the restarted ones that do not answer in full yet)."""
        if not self._rejoin_since and not self._excused:  # the hot path: once per answer
            return all(s >= now_ns for t, s in self._latest.items() if t not in self._given_up)
        if self._excused and max(self._excused.values()) < now_ns:
            self._excused = {}  # their tick has passed
        return all(s >= now_ns for t, s in self._latest.items()
                   if self._waited(t, now_ns, rejoining) and self._excused.get(t) != now_ns)

    def excuse(self, answer_topics: list[str], at_ns: int) -> None:
        """Do not wait for these controllers at tick ``at_ns`` (a neighbour of theirs died just
        before it); ticks before it forget the excuses of older ticks."""
        self._excused = {t: s for t, s in self._excused.items() if s >= at_ns}
        self._excused.update((t, at_ns) for t in answer_topics if t in self.answers)

    def drop(self, answer_topics: list[str]) -> None:
        """Stop waiting for these controllers (until they answer); topics that are not answer
        topics are ignored."""
        for t in answer_topics:
            if self._provisional.pop(t, None) is not None:
                self._latest[t] = -1
        self._given_up.update(t for t in answer_topics if t in self._latest)

    def waiting(self, now_ns: int) -> list[str]:
        """The controllers waited for that have not answered ``now_ns`` yet."""
        return [t for t, s in self._latest.items() if s < now_ns and self._waited(t, now_ns, True)]

    def silent(self) -> list[str]:
        """The controllers that have never answered."""
        return [t for t, s in self._latest.items() if s < 0 and self._waited(t, 0, False)]

    def give_up(self, now_ns: int, keep_silent: bool = False) -> list[str]:
        """Stop waiting for the controllers late at ``now_ns`` (with ``keep_silent``: except
        those that never answered); returns them."""
        late = [t for t, s in self._latest.items() if s < now_ns and self._waited(t, now_ns, False)
                and not (keep_silent and s < 0)]
        self._given_up.update(late)
        return late


def has_estimate(data: bytes) -> bool:
    """Whether a raw leader_estimate holds an estimate (not the "none at this tick" marker)."""
    try:
        return not cdr.is_no_estimate(cdr.decode_estimate(data))
    except cdr.CdrError:  # a message we cannot read is no estimate
        return False

