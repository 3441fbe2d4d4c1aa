"""``observer_node``: follower i's distributed estimate of the leader's state (SPEC 3).

Hears only its in-neighbours' ``/<j>/leader_estimate`` and, when pinned, the leader's
``/<leader>/odom``; publishes ``leader_estimate`` (swarm_interfaces/LeaderEstimate: x, y, theta,
v, omega with their rates) once per period of simulated time, stamped with the tick. When it has
no estimate (before anything was heard, or with every source silent) it publishes the same message
with ``valid`` false: "no estimate at this tick", which lets its follower hold still at once and
its neighbours drop it from their sums.

At tick t_k it steps from what it heard stamped no later than t_{k-1}, each input carried to the
time of use along its rates (formation_core.observer). It waits until every live source's t_{k-1}
message is in (at the latest until the next tick), so the result does not depend on the order in
which messages arrive. In the ordered mode (``mode: ordered``, the default) it also waits for the
t_k message of every ``upstream`` source (an in-neighbour nearer the leader, and the leader's
odometry when pinned) that spoke at t_{k-1}, and steps from those (docs/observer.md): the waits go
to strictly fewer hops, so they end on any graph, cycles included. A source silent for
``neighbour_timeout_s`` drops out of the sums (logged once) and comes back when it speaks again.
Bad input (malformed, non-finite or absurd, stamped far ahead of the clock, a /clock tick jumping
over a second ahead) is said (throttled) and ignored; so is a neighbour's sample it could not
give after its previous one (``formation_core.observer.sample_problem``), or one too far from its
own prediction (``disagreement_problem``), both counted on ``refused_estimates``. A non-finite
step result is never published (the estimate restarts from the sources).

With ``link_*`` parameters (the topology's ``links``), every source's messages pass through a simulated
lossy, late link first (swarm_ros/links.py): lost ones never arrive, late ones arrive on a later
tick and are carried forward from their own stamps like any other.
"""
from __future__ import annotations

import math
from collections import deque
from functools import partial

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

from formation_core.observer import (
    FRESH_TOLERANCE_S,
    Gate,
    LeaderEstimate,
    ObserverMode,
    SampleLimits,
    Source,
    disagreement_problem,
    from_leader_state,
    sample_problem,
)
from formation_core.plausibility import MotionLimits, OdometryCheck, OdometrySample
from formation_core.steps import observe
from swarm_ros import cdr, convert, intruders, links, params, refusals, ticks, topics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin

HISTORY = 8


class ObserverNode(Node):
    def __init__(self, clock_hub: ticks.ClockHub | None = None, qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__(params.OBSERVER, **kwargs)
        p = params.declare(self, params.OBSERVER)
        self._gains = params.observer_gains(p)
        self._period_ns = convert.period_ns(p["rate_hz"])
        self._timeout_s = float(p["neighbour_timeout_s"])
        self._mode = ObserverMode(p["mode"])
        self._frame = p["world_frame"]
        self.neighbours = [str(n).strip() for n in p["neighbours"] if str(n).strip()]
        self.leader = p["leader"].strip()
        self._weights = {j: 1.0 for j in self.neighbours}
        if self.leader:
            self._weights[self.leader] = float(p["leader_weight"])
        # nearer the leader: their estimate of this tick is waited for (the ordered mode)
        self._upstream = {str(n).strip() for n in p["upstream"]} & set(self.neighbours)
        if self.leader:
            self._upstream.add(self.leader)
        self._stamps: dict[str, deque[float]] = {}  # recent stamps of each source, estimate or not
        # the plausibility of a neighbour's sample (formation_core.observer), every mode
        self._limits = SampleLimits(float(p["leader_max_speed_m_s"]),
                                    float(p["leader_max_turn_rate_rad_s"]),
                                    tolerance_m=float(p["plausibility_tolerance_m"]),
                                    tolerance_rad=float(p["plausibility_tolerance_rad"]),
                                    period_s=self._period_ns / convert.NS_PER_S)
        self._leader_odometry = OdometryCheck(MotionLimits(
            float(p["leader_max_speed_m_s"]), float(p["leader_max_turn_rate_rad_s"]),
            restart_s=self._timeout_s))
        self._gate = Gate(float(p["gate_m"]), float(p["gate_rad"]), float(p["gate_m_s"]),
                          float(p["gate_rad_s"]), float(p["gate_hold_s"]))
        self._agreed_s = -math.inf  # latest stamp of a neighbour's sample that agreed
        self._gate_started_s = -math.inf  # when the estimate last started from its sources
        self._tolerate = int(p["faulty_neighbours"])
        self._accepted: dict[str, LeaderEstimate] = {}  # each neighbour's last sample taken
        self._heard: dict[str, deque[LeaderEstimate]] = {}
        self._spoke: dict[str, float] = {}  # latest stamp from each source, estimate or not
        self._due_s: float | None = None  # a tick whose step waits for a source
        self._silent: set[str] = set()
        self._leader_latency_s = float(p["leader_pose_latency_s"])
        self._leader_late = self._leader_latency_s > 0.0 or bool(p["leader_pose_stamped_at_measurement"])
        self._lag: dict[str, float] = {}  # how far a late source's stamps trail the clock [s]
        self.estimate: LeaderEstimate | None = None
        self._next_ns = 0
        self._now_ns = -1
        self._warn = Throttle(self.get_logger().warning)
        self._refuse = Throttle(self.get_logger().warning)  # implausible samples, counted
        self._gated = Throttle(self.get_logger().warning)  # samples outside the gate, counted
        self.links = links.channels(p, self.get_namespace().strip("/"))
        self._releasing = False

        self._pub = self.create_publisher(LeaderEstimateMsg, topics.LEADER_ESTIMATE, qos.state)
        self._counts = refusals.Counts(self, topics.REFUSED_ESTIMATES, qos.state)
        for j in self.neighbours:
            self._heard[j] = deque(maxlen=HISTORY)
            self.create_subscription(  # raw CDR (swarm_ros/cdr.py): no message objects
                LeaderEstimateMsg, topics.qualified(j, topics.LEADER_ESTIMATE),
                partial(self._on_neighbour, j), qos.state, raw=True,
            )
        if self.leader:
            self._heard[self.leader] = deque(maxlen=HISTORY)
            self.create_subscription(Odometry, topics.qualified(self.leader, topics.ODOM),
                                     self._on_leader, qos.state, raw=True)
        ticks.subscribe(self, self._on_clock, clock_hub, qos.clock_ticks)
        # a source whose topic has a second writer is dropped from the sums until it is gone:
        # which writer sent a message cannot be told (swarm_ros/intruders.py)
        self._source_topics = {j: topics.qualified(j, topics.LEADER_ESTIMATE)
                               for j in self.neighbours}
        if self.leader:
            self._source_topics[self.leader] = topics.qualified(self.leader, topics.ODOM)
        self._guard = intruders.Guard(self, self._source_topics.values(),
                                      "dropped from this observer's sums until it is gone",
                                      "back in this observer's sums")

    def _through_link(self, name: str, msg: bytes, stamp_ns: int) -> bool:
        """Whether ``msg`` goes on now; a faulty link keeps it (or loses it) and says only that
        ``name`` spoke at ``stamp_ns``, so that the step does not wait for it."""
        link = self.links.get(name)
        if link is None or self._releasing:
            return True
        link.offer(msg, max(self._now_ns, 0) / convert.NS_PER_S)
        self._spoken(name, stamp_ns / convert.NS_PER_S)
        self._release()
        self._try_step()
        return False

    def _release(self) -> None:
        """Deliver what the faulty links hold and is due at the current tick."""
        now_s = max(self._now_ns, 0) / convert.NS_PER_S
        for name, link in self.links.items():
            for msg in link.due(now_s):
                self._releasing = True
                try:
                    if name == self.leader:
                        self._on_leader(msg)
                    else:
                        self._on_neighbour(name, msg)
                finally:
                    self._releasing = False

    def _on_neighbour(self, name: str, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_estimate, data, self._warn, f"estimate from {name}")
        if msg is None:
            return
        problem = convert.stamp_problem(msg, self._now_ns)
        if problem is not None:  # taken, it would stand for ticks to come
            self._warn(f"ignoring an estimate from {name}: {problem}")
            return
        if not self._through_link(name, data, msg.stamp_ns):
            return
        if cdr.is_no_estimate(msg):
            self._spoken(name, msg.stamp_ns / convert.NS_PER_S)
            self._try_step()
            return
        est = cdr.leader_estimate(msg)
        if est is None or not convert.all_plausible(est.pose, est.v, est.omega, est.pose_rate,
                                                    est.v_rate, est.omega_rate):
            self._warn(f"ignoring a malformed, non-finite or absurd estimate from {name}")
            return
        link = self.links.get(name)
        if link is not None and link.lies:  # a lying neighbour (the topology's links.lies)
            est = link.falsified(est, max(self._now_ns, 0) / convert.NS_PER_S)
        if not (self._plausible(name, est) and self._agrees(name, est)):
            self._spoken(name, est.stamp_s)  # it spoke for that tick (no wait), nothing taken
            self._try_step()
            return
        self._remember(name, est)

    @property
    def refused_samples(self) -> int:
        """Samples refused so far: neighbours' no leader could give (:func:`sample_problem`),
        and the leader's odometries no robot of its kind could (:class:`OdometryCheck`)."""
        return self._refuse.count

    @property
    def gated_samples(self) -> int:
        """Neighbours' samples gated so far (:func:`disagreement_problem`)."""
        return self._gated.count

    def _plausible(self, name: str, est: LeaderEstimate) -> bool:
        """Whether ``est`` could follow what ``name`` said before (its last sample taken, within
        the neighbour timeout; none: only the leader's physics); said and counted if not."""
        last = self._accepted.get(name)
        if last is not None and est.stamp_s <= last.stamp_s:
            return True  # a duplicate or a late one: _remember orders or drops it
        if last is not None and est.stamp_s - last.stamp_s > self._timeout_s:
            last = None
        problem = sample_problem(est, last, self._limits)
        if problem is not None:
            self._refuse(f"refusing an estimate from {name} stamped {est.stamp_s:.3f} s: {problem}")
            return False
        return True

    def _agrees(self, name: str, est: LeaderEstimate) -> bool:
        """Whether ``est`` is within the gate of this observer's own prediction (always, with no
        estimate of its own, or once nothing agreed for ``gate_hold_s``: the prediction is then
        the one in doubt, and the observer starts again from its sources); said and counted if
        not. A sample taken becomes its sender's reference for :meth:`_plausible`."""
        own = self.estimate
        coasted = 0.0 if own is None else max(0.0, own.stamp_s - self._agreed_s)
        if (own is not None and coasted > self._gate.hold_s
                and own.stamp_s - self._gate_started_s > self._gate.hold_s):
            self.get_logger().warning(
                f"no source agreed with this observer's prediction for {coasted:.1f} s: "
                "starting again from the sources")
            self.estimate = own = None
        if own is not None and est.stamp_s - own.stamp_s <= self._timeout_s:  # else it restarts
            problem = disagreement_problem(est.carried_to(own.stamp_s), own, self._gate, coasted)
            if problem is not None:
                self._gated(f"gating an estimate from {name} stamped {est.stamp_s:.3f} s: {problem}")
                return False
        self._agreed_s = max(self._agreed_s, est.stamp_s)
        self._accepted[name] = est
        return True

    def _on_leader(self, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_odometry, data, self._warn,
                              f"odometry of the leader {self.leader}")
        if msg is None:
            return
        t_ns, pose, v, w = convert.odometry_values(msg)
        problem = convert.input_problem(msg, self._now_ns, pose, v, w)
        if problem is not None:
            self._warn(f"ignoring an odometry of the leader {self.leader}: {problem}")
            return
        problem = self._leader_odometry.problem(OdometrySample(t_ns / convert.NS_PER_S, tuple(pose), v, w))
        if problem is not None:
            self._refuse(f"refusing an odometry of the leader {self.leader} stamped "
                         f"{t_ns / convert.NS_PER_S:.3f} s: {problem}")
            self._spoken(self.leader, t_ns / convert.NS_PER_S)
            self._try_step()
            return
        self._agreed_s = max(self._agreed_s, t_ns / convert.NS_PER_S)  # the leader itself
        if not self._through_link(self.leader, data, t_ns):
            return
        # a late pose source: measured latency_s before its stamp (arrival stamps), and late by
        # what it lags the clock (measurement stamps): its tick's message is waited for so late
        t = t_ns / convert.NS_PER_S - self._leader_latency_s
        if self._leader_late:
            self._lag[self.leader] = max(0.0, self._now_ns / convert.NS_PER_S - t)
        history = self._heard[self.leader]
        older = [e for e in history if e.stamp_s < t]
        rates = (0.0, 0.0)
        if older:  # the leader's acceleration: difference with the previous odometry by stamp
            last = older[-1]
            dt = t - last.stamp_s
            rates = ((v - last.v) / dt, (w - last.omega) / dt)
        self._remember(self.leader, from_leader_state(t, pose, v, w, *rates))

    def _remember(self, name: str, est: LeaderEstimate) -> None:
        """Keep each source's recent messages in stamp order (they may arrive out of order)."""
        history = self._heard[name]
        if any(e.stamp_s == est.stamp_s for e in history):
            return  # a duplicate
        history.append(est)
        if len(history) > 1 and history[-2].stamp_s > est.stamp_s:
            ordered = sorted(history, key=lambda e: e.stamp_s)
            history.clear()
            history.extend(ordered)
        self._spoken(name, est.stamp_s)
        self._try_step()

    def _spoken(self, name: str, stamp_s: float) -> None:
        """``name`` spoke for ``stamp_s`` (an estimate, a "none", or a message a link holds)."""
        self._spoke[name] = max(self._spoke.get(name, -math.inf), stamp_s)
        self._stamps.setdefault(name, deque(maxlen=HISTORY)).append(stamp_s)

    def _waits_fresh(self, name: str) -> bool:
        """Whether ``name`` is waited for as a fresh source (the ordered mode's upstream, not a
        late pose source), its messages then waited for in their own tick."""
        return (self._mode is ObserverMode.ORDERED and name in self._upstream
                and not (name == self.leader and self._leader_late))

    def _fresh(self, name: str, t: float) -> bool:
        """Whether the ordered step at ``t`` takes ``name``'s sample of ``t``: an upstream source
        (not a late pose source: its samples are never of this tick) that spoke for the tick
        before; that one is waited for, so the choice does not depend on arrival order."""
        if not self._waits_fresh(name):
            return False
        before = t - self._period_ns / convert.NS_PER_S
        return any(abs(s - before) <= FRESH_TOLERANCE_S for s in self._stamps.get(name, ()))

    def _on_clock(self, msg: Clock) -> None:
        problem = convert.clock_problem(msg.clock, self._now_ns)
        if problem is not None:
            self._warn(f"ignoring a /clock tick: {problem}")
            return
        now_ns = convert.stamp_ns(msg.clock)
        if now_ns <= self._now_ns:
            return
        self._now_ns = now_ns
        if now_ns < self._next_ns:
            return
        self._next_ns = (now_ns // self._period_ns + 1) * self._period_ns  # next multiple
        if self._due_s is not None:
            self._step(self._due_s)  # a source never delivered: step with what there is
        self._due_s = now_ns / convert.NS_PER_S
        self._release()
        self._try_step()

    def _try_step(self) -> None:
        """Step the due tick once every live source has spoken for the previous one."""
        if self._due_s is None:
            return
        period = self._period_ns / convert.NS_PER_S
        previous = self._due_s - period
        # waited for: a source that spoke for the tick before (one that missed a tick, dead or
        # cut off, is used while it is fresh but not waited for: lockstep never stalls on it)
        # (an ordered observer waited for an upstream source's t_{k-1} message a tick ago, as
        # fresh: that one is not waited for twice)
        waiting = [name for name, stamp in self._spoke.items()
                   if (previous - period - 1e-9 <= stamp + self._lag.get(name, 0.0) < previous - 1e-9
                       and not self._waits_fresh(name))
                   or (stamp < self._due_s - FRESH_TOLERANCE_S and self._fresh(name, self._due_s))]
        if not waiting:
            due, self._due_s = self._due_s, None
            self._step(due)

    def _step(self, t: float) -> None:
        half = 0.5 * self._period_ns / convert.NS_PER_S
        heard = []
        for name, history in self._heard.items():
            if self._guard.intruded(self._source_topics[name]):
                continue  # an intruder writes its topic too (said by the guard)
            fresh = self._fresh(name, t)
            cutoff = t + half if fresh else t - half
            usable = [e for e in history if e.stamp_s <= cutoff]
            alive = bool(usable) and t - usable[-1].stamp_s <= self._timeout_s
            if alive:
                latest = usable[-1]
                previous = (usable[-2] if fresh and len(usable) > 1 and latest.stamp_s > t - half
                            else None)
                heard.append(Source(self._weights[name], latest, previous, name in self._upstream))
                if name in self._silent:
                    self._silent.discard(name)
                    self.get_logger().info(f"{name} speaks again: back in the sums")
            elif usable and name not in self._silent:
                self._silent.add(name)
                self.get_logger().warning(
                    f"{name} silent for more than {self._timeout_s:.2f} s: dropped from the sums")
        t_ns = int(round(t * convert.NS_PER_S))
        # refused_estimates (x: refused, y: gated so far) on the ticks a count rose
        self._counts.publish(t_ns, (self._refuse.count, self._gated.count))
        if not heard:
            if self.estimate is not None:
                self._warn("no live source: publishing no estimate")
            self._pub.publish(cdr.encode_no_estimate(t_ns, self._frame))
            return
        restarted = self.estimate is None
        estimate = observe(self.estimate, heard, self._gains, t, self._mode,
                           restart_after_s=self._timeout_s, tolerate=self._tolerate)
        if restarted:
            self._gate_started_s = t
        if estimate is None:
            self._warn("the observer step gave a non-finite estimate: restarting from the sources")
            self.estimate = None
            self._pub.publish(cdr.encode_no_estimate(t_ns, self._frame))
            return
        self.estimate = estimate
        self._pub.publish(cdr.encode_leader_estimate(self.estimate, self._frame))


def main(args: list[str] | None = None) -> None:
    spin(ObserverNode, args, qos=DEFAULT_QOS)
