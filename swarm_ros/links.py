"""The fault layer of a communication link: what a receiver gets of a neighbour's messages.

The observer of follower i passes every message of in-neighbour j through the channel of link
j -> i (configured in the topology's ``links``: drop probability, added delay, outage windows,
seed). A message is lost with probability ``drop`` or when it is sent during an outage; otherwise
it is delivered ``delay_s`` later, on the receiver's simulated time. Pure and seeded, so a lockstep
run with faults is as reproducible as one without.

The receiver learns *that* j spoke at a stamp at once (:meth:`LinkChannel.offer` returns), and
*what* it said only when the message is due: the observer then never waits for a message that
the link lost or holds back, exactly as in real time, where it steps at its tick with whatever has
arrived.
"""
from __future__ import annotations

import math
import zlib
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_core.observer import LeaderEstimate
from formation_core.topology import Lie

LIE_FIELDS = 9  # link_lies per lie: source index, start_s, duration_s, x, y, v, omega, dx, dy


@dataclass
class LinkChannel:
    drop: float = 0.0
    delay_s: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()
    seed: int = 0
    name: str = ""  # the link, e.g. "f1->f2": with the seed, it picks the random stream
    lies: tuple[Lie, ...] = ()
    sent: int = 0
    lost: int = 0
    lied: int = 0  # estimates this link made false
    _queue: deque = field(default_factory=deque)
    _rng: Any = None

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([self.seed, zlib.crc32(self.name.encode())])

    def in_outage(self, now_s: float) -> bool:
        return any(start <= now_s < start + length for start, length in self.outages)

    def offer(self, payload: Any, now_s: float) -> bool:
        """A message sent at ``now_s`` (receiver's time); False when the link loses it."""
        self.sent += 1
        lost = self.in_outage(now_s) or (self.drop > 0.0 and self._rng.random() < self.drop)
        if lost:
            self.lost += 1
            return False
        self._queue.append((now_s + self.delay_s, payload))
        return True

    def falsified(self, est: LeaderEstimate, now_s: float) -> LeaderEstimate:
        """``est`` as a lie in force at ``now_s`` (the receiver's time) makes it (:class:`Lie`)."""
        lie = next((x for x in self.lies if x.start_s <= now_s < x.start_s + x.duration_s), None)
        if lie is None:
            return est
        self.lied += 1
        x = est.pose[0] + lie.shift_m[0] if lie.x is None else lie.x
        y = est.pose[1] + lie.shift_m[1] if lie.y is None else lie.y
        th = est.pose[2]
        if lie.v is None and lie.omega is None:
            return LeaderEstimate(est.stamp_s, (x, y, th), est.pose_rate, est.v, est.v_rate,
                                  est.omega, est.omega_rate)
        v = est.v if lie.v is None else lie.v
        w = est.omega if lie.omega is None else lie.omega
        return LeaderEstimate(est.stamp_s, (x, y, th), (v * math.cos(th), v * math.sin(th), w),
                              v, 0.0, w, 0.0)

    def due(self, now_s: float) -> list[Any]:
        """The messages whose delivery time has come, in the order they were sent."""
        out = []
        while self._queue and self._queue[0][0] <= now_s + 1e-9:
            out.append(self._queue.popleft()[1])
        return out


def channels(p: Mapping[str, Any], receiver: str) -> dict[str, LinkChannel]:
    """Channels of ``receiver`` from the observer's ``link_*`` parameters (:func:`parameters`;
    no sources: perfect links)."""
    sources = list(p["link_sources"])
    columns = [list(p[k]) for k in ("link_drop", "link_delay_s", "link_seed")]
    if any(len(c) != len(sources) for c in columns) or len(p["link_outages"]) % 3:
        raise ValueError("link_sources, link_drop, link_delay_s and link_seed need one entry per "
                         "source, link_outages three values (source index, start_s, duration_s) each")
    outages: dict[int, list[tuple[float, float]]] = {}
    rows = list(p["link_outages"])
    for k in range(0, len(rows), 3):
        outages.setdefault(int(rows[k]), []).append((float(rows[k + 1]), float(rows[k + 2])))
    lies: dict[int, list[Lie]] = {}
    rows = [float(v) for v in p["link_lies"]]
    if len(rows) % LIE_FIELDS:
        raise ValueError(f"link_lies needs {LIE_FIELDS} values per lie (source index, start_s, "
                         "duration_s, x, y, v, omega, dx, dy; NaN: kept)")
    for k in range(0, len(rows), LIE_FIELDS):
        n, start, length, x, y, v, w, dx, dy = rows[k:k + LIE_FIELDS]
        lies.setdefault(int(n), []).append(Lie(start, length, *(
            None if math.isnan(c) else c for c in (x, y, v, w)), shift_m=(dx, dy)))
    return {source: LinkChannel(float(drop), float(delay), tuple(outages.get(n, ())), int(seed),
                                f"{source}->{receiver}", tuple(lies.get(n, ())))
            for n, (source, drop, delay, seed) in enumerate(zip(sources, *columns, strict=True))}


def parameters(faults: Mapping[str, Any]) -> dict[str, list[Any]]:
    """The observer's ``link_*`` parameters for a receiver: ``faults`` maps a source to its
    LinkFault."""
    ordered = sorted(faults.items())
    return {"link_sources": [j for j, _ in ordered],
            "link_drop": [f.drop for _, f in ordered],
            "link_delay_s": [f.delay_s for _, f in ordered],
            "link_seed": [float(f.seed) for _, f in ordered],
            "link_outages": [v for n, (_, f) in enumerate(ordered) for start, length in f.outages
                             for v in (float(n), start, length)],
            "link_lies": [v for n, (_, f) in enumerate(ordered) for lie in f.lies
                          for v in (float(n), lie.start_s, lie.duration_s,
                                    *(math.nan if c is None else float(c)
                                      for c in (lie.x, lie.y, lie.v, lie.omega)),
                                    *map(float, lie.shift_m))]}
