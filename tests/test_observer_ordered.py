"""The ordered observer (docs/observer.md): exact consensus tracking, error independent of hops,
the graph's order without deadlock on a cycle, and a result independent of arrival order."""
from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pytest

from bringup_scripts.bench.model import observer_errors
from bringup_scripts.bringup import plan, topology_file
from formation_core import observer
from formation_core.observer import (
    EstimateArrays,
    LeaderEstimate,
    ObserverGains,
    Source,
    from_leader_state,
    ordered_step,
    ordered_update,
    ordered_weights,
)
from formation_core.topology import hop_depths
from swarm_ros import convert, params

GAINS = ObserverGains(1.0, 800.0, 20.0, 250.0, 20.0)
H = 0.02


def _random_estimates(rng: np.random.Generator, shape: tuple[int, ...]) -> EstimateArrays:
    pose = rng.normal(size=(*shape, 3))
    pose[..., 2] = observer.wrap_angle(pose[..., 2])
    return EstimateArrays(pose, rng.normal(size=(*shape, 3)), *(rng.normal(size=shape) * s
                                                                for s in (1.0, 0.5, 1.0, 0.5)))


def test_fresh_sources_give_exact_consensus_tracking() -> None:
    """What the convergence argument rests on: whatever the sources did over the step, the pose's
    disagreement with their weighted mean is multiplied by exp(-Theta h), and the speeds'
    follows the closed-form decay of e' = -alpha d e - beta sat(d e)."""
    rng = np.random.default_rng(7)
    runs, sources = 5, 3
    own = _random_estimates(rng, (runs,))
    own.pose[:, :2] *= 0.1  # near the sources: the headings' wrapped differences stay small
    now = _random_estimates(rng, (runs, sources))
    later = _random_estimates(rng, (runs, sources))
    for e in (now, later):
        e.pose[..., 2] = 0.1 * e.pose[..., 2]
    weights = rng.uniform(0.5, 2.0, size=(runs, sources))
    new = ordered_update(own, weights, now, later, GAINS, H)
    d = weights.sum(axis=1)

    def mean(a: np.ndarray) -> np.ndarray:
        return (weights * a).sum(axis=1) / d

    decay = math.exp(-GAINS.theta * H)
    for c in range(2):
        np.testing.assert_allclose(new.pose[:, c] - mean(later.pose[..., c]),
                                   decay * (own.pose[:, c] - mean(now.pose[..., c])), atol=1e-12)
    np.testing.assert_allclose(new.pose[:, 2] - mean(later.pose[..., 2]),
                               decay * (own.pose[:, 2] - mean(now.pose[..., 2])), atol=1e-12)
    e_v = observer._decay_saturated(own.v - mean(now.v), GAINS.alpha1 * d, GAINS.beta1, d, H)
    e_w = observer._decay_saturated(own.omega - mean(now.omega), GAINS.alpha2 * d, GAINS.beta2,
                                    d, H)
    np.testing.assert_allclose(new.v - mean(later.v), e_v, atol=1e-12)
    np.testing.assert_allclose(new.omega - mean(later.omega), e_w, atol=1e-12)
    assert np.all(np.abs(e_v) < np.abs(own.v - mean(now.v)))  # the disagreement shrinks


def _estimate(t: float, x: float, v: float = 1.0, omega: float = 0.3) -> LeaderEstimate:
    return from_leader_state(t, (x, 0.2 * x, 0.1 * x), v, omega, 0.1, -0.2)


def test_the_node_step_is_the_array_step() -> None:
    """ordered_step (floats, what the node calls) against ordered_update (arrays, the tick's)."""
    own = _estimate(1.0, 0.9)
    sources = [Source(1.0, _estimate(1.02, 1.1), _estimate(1.0, 1.05), True),
               Source(10.0, _estimate(1.02, 1.2, 1.1), _estimate(1.0, 1.15, 1.05), True),
               Source(1.0, _estimate(1.0, 3.0), None, False)]  # not upstream: not summed
    got = ordered_step(own, sources, GAINS, 1.02)
    weights = np.array([[1.0, 10.0, 0.0]])
    now = observer.stack_sources([s.previous or s.estimate for s in sources])
    later = observer.stack_sources([s.estimate for s in sources])
    want = ordered_update(observer.stack_sources([own]), weights,
                          EstimateArrays(*(a[None] for a in now)),
                          EstimateArrays(*(a[None] for a in later)), GAINS, H)
    np.testing.assert_allclose(got.as_array(), [*want.pose[0], want.v[0], want.omega[0]],
                               rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(got.pose_rate, want.pose_rate[0], rtol=0.0, atol=1e-12)


def test_upstream_sources_are_summed_while_one_is_alive_else_every_live_one() -> None:
    weights = np.array([1.0, 1.0, 10.0])
    upstream = np.array([True, False, True])
    np.testing.assert_array_equal(
        ordered_weights(weights, upstream, np.array([True, True, True])), [1.0, 0.0, 10.0])
    np.testing.assert_array_equal(
        ordered_weights(weights, upstream, np.array([False, True, True])), [0.0, 0.0, 10.0])
    # everything nearer the leader silent: the delay-aware fallback on what is left
    np.testing.assert_array_equal(
        ordered_weights(weights, upstream, np.array([False, True, False])), [0.0, 1.0, 0.0])


def test_a_stale_upstream_source_is_carried_as_in_the_delay_aware_step() -> None:
    """An upstream source that missed this tick (its latest is of the tick before) is carried
    from its stamp: the ordered step is then the delay-aware one."""
    own = _estimate(1.0, 0.9)
    lead = _estimate(1.0, 1.1)
    got = ordered_step(own, [Source(1.0, lead, None, True)], GAINS, 1.02)
    want = observer.observer_step(own, [(1.0, lead)], GAINS, 1.02)
    np.testing.assert_allclose(got.as_array(), want.as_array(), rtol=0.0, atol=1e-12)


def test_the_triangle_cycle_waits_only_towards_the_leader() -> None:
    """triangle.yaml has the cycle f1 -> f2 -> f3 -> f1: f1 does not wait for f3 (deeper), so the
    waits are acyclic; the plan passes each observer its upstream sources."""
    topo = topology_file.load("triangle.yaml")
    assert hop_depths(list(topo.edges), "leader") == {"leader": 0, "f1": 1, "f2": 2, "f3": 3}
    assert (topo.upstream("f1"), topo.upstream("f2"), topo.upstream("f3")) == ((), ("f1",), ("f2",))
    launches = {n.robot: dict(n.parameters) for n in plan.plan_nodes(topo)
                if n.kind == params.OBSERVER}
    # an empty array is left to the node's typed default (empty)
    assert "upstream" not in launches["f1"] and launches["f1"]["neighbours"] == ["f3"]
    assert launches["f3"]["upstream"] == ["f2"]


# the 63-hop chain of issue 24: delay-aware 0.62 m, 6.3 rad/s after 30 s. A shorter run (4 s,
# RMS after 2 s) keeps the test quick; the delay-aware observer is already far off by then.
HOPS_BOUND_M, HOPS_BOUND_RADPS = 1e-3, 1e-2


def test_the_last_of_63_hops_estimates_as_well_as_the_first() -> None:
    ordered = observer_errors(63, 50.0, "ordered", 4.0)
    first, last = ordered[0], ordered[-1]
    assert last[0] < HOPS_BOUND_M and last[2] < HOPS_BOUND_RADPS, last
    assert last[0] <= first[0] + 1e-9 and last[2] <= first[2] + 1e-9
    delay_aware = observer_errors(63, 50.0, "delay_aware", 4.0)[-1]
    assert delay_aware[0] > HOPS_BOUND_M or delay_aware[2] > HOPS_BOUND_RADPS, delay_aware


def test_the_model_is_deterministic() -> None:
    a = observer_errors(8, 50.0, "ordered", 3.0)
    b = observer_errors(8, 50.0, "ordered", 3.0)
    assert a == b


# -- the node ---------------------------------------------------------------------------------


class _Rig:
    """An ordered observer node ``f2`` hearing ``f1`` (upstream) and ``f3`` (not), and a feeder
    that plays the clock, the neighbours and the leader."""

    def __init__(self, neighbours: list[str], upstream: list[str], leader: str = "",
                 **parameters: object) -> None:
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rosgraph_msgs.msg import Clock
        from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

        from observer_node.node import ObserverNode

        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        overrides = [Parameter("neighbours", value=neighbours), Parameter("leader", value=leader),
                     Parameter("mode", value="ordered")]
        if upstream:  # an empty list has no ROS type: the typed default is empty
            overrides.append(Parameter("upstream", value=upstream))
        overrides += [Parameter(k, value=v) for k, v in parameters.items()]
        self.node = ObserverNode(namespace="f2", context=self.context,
                                 parameter_overrides=overrides)
        self.feeder = rclpy.create_node("feeder", context=self.context)
        self.clock = self.feeder.create_publisher(Clock, "/clock", 100)
        self.pubs = {j: self.feeder.create_publisher(LeaderEstimateMsg, f"/{j}/leader_estimate", 100)
                     for j in neighbours}
        if leader:
            self.pubs[leader] = self.feeder.create_publisher(Odometry, f"/{leader}/odom", 100)
        self.got: list[LeaderEstimateMsg] = []
        self.feeder.create_subscription(LeaderEstimateMsg, "/f2/leader_estimate", self.got.append, 100)
        self._clock_type = Clock
        for n in (self.node, self.feeder):
            self.executor.add_node(n)
        deadline = time.monotonic() + 20
        while (any(p.get_subscription_count() == 0 for p in self.pubs.values())
               or self.clock.get_subscription_count() == 0):
            assert time.monotonic() < deadline, "the observer never subscribed"
            self.executor.spin_once(timeout_sec=0.05)

    def spin_until(self, done: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.002)
        return True

    def publish_clock(self, t_ns: int) -> None:
        self.clock.publish(self._clock_type(clock=convert.to_stamp(t_ns)))

    def estimate(self, j: str, e: LeaderEstimate) -> None:
        self.pubs[j].publish(convert.leader_estimate_msg(e, "world"))

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        self.feeder.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _sample(t: float) -> LeaderEstimate:
    """A leader on an arc, as an upstream estimate of tick t."""
    return from_leader_state(t, (math.sin(t), 1.0 - math.cos(t), t), 1.0, 1.0)


@pytest.mark.graph
def test_an_ordered_node_answers_on_a_cycle_without_waiting_for_the_deeper_neighbour(
        domain_id: int) -> None:
    """The cycle of triangle.yaml seen from f1 (here named f2 between its leader and f3): f3
    answers each tick only after this observer did, as it would downstream. The observer must
    not wait for f3's estimate of the tick, or the cycle would stall: every tick is answered."""
    rig = _Rig(["f3"], [], leader="leader")
    try:
        for k in range(30):
            t_ns = k * 20_000_000
            t = t_ns / 1e9
            rig.publish_clock(t_ns)
            state = _sample(t)
            rig.pubs["leader"].publish(convert.odometry(t_ns, state.pose, 1.0, 1.0, "world", "leader"))
            assert rig.spin_until(lambda k=k: len(rig.got) > k), f"tick {k} not answered"
            assert abs(convert.stamp_ns(rig.got[k].header.stamp) - t_ns) < 1000
            rig.estimate("f3", _sample(t))  # downstream answers after us
            rig.spin_until(lambda: False, 0.01)
        valid = [m for m in rig.got if m.valid]
        assert len(valid) >= 28
        # from the leader's odometry of each tick: the estimate is the leader's state there
        last = valid[-1]
        t = convert.stamp_ns(last.header.stamp) / 1e9
        assert last.x == pytest.approx(math.sin(t), abs=1e-9)
    finally:
        rig.close()


def _run_order(rig: _Rig, upstream_first: bool, ticks: int = 25) -> list[tuple[float, ...]]:
    """Ticks where the upstream estimate of t arrives before (or after) the clock of t."""
    out = []
    for k in range(ticks):
        t_ns = k * 20_000_000
        t = t_ns / 1e9
        if upstream_first:
            rig.estimate("f1", _sample(t))
            rig.estimate("f3", _sample(t - 0.02) if k else _sample(0.0))
            rig.spin_until(lambda: False, 0.01)
            rig.publish_clock(t_ns)
        else:
            rig.publish_clock(t_ns)
            rig.spin_until(lambda: False, 0.01)
            rig.estimate("f3", _sample(t - 0.02) if k else _sample(0.0))
            rig.estimate("f1", _sample(t))
        assert rig.spin_until(lambda k=k: len(rig.got) > k), f"tick {k} not answered"
    for m in rig.got:
        out.append((m.valid, m.x, m.y, m.theta, m.v, m.omega, m.v_rate, m.omega_rate))
    return out


@pytest.mark.graph
def test_an_ordered_node_does_not_depend_on_arrival_order(domain_id: int) -> None:
    """The same messages, the upstream's estimate of each tick before or after that tick's clock:
    the same estimates, bit for bit (the choice of what is fresh is made on stamps only)."""
    results = []
    for upstream_first in (True, False):
        rig = _Rig(["f1", "f3"], ["f1"])
        try:
            results.append(_run_order(rig, upstream_first))
        finally:
            rig.close()
    assert len(results[0]) == len(results[1])
    assert results[0] == results[1]
    assert sum(1 for r in results[0] if r[0]) >= 20
    # and what was used is the upstream's estimate of each tick, not of the tick before
    assert results[0][-1][1] == pytest.approx(math.sin(24 * 0.02), abs=1e-9)


# -- plausibility of a neighbour's sample (issue 26: the freshest sample must not simply win) ---


def test_a_sample_that_jumps_or_outruns_the_leader_is_refused() -> None:
    limits = observer.SampleLimits(max_speed_m_s=10.0, max_turn_rate_rad_s=100.0)
    before = _sample(1.0)
    assert observer.sample_problem(_sample(1.02), before, limits) is None  # along the arc
    assert observer.sample_problem(_sample(1.5), before, limits) is None  # a few lost between
    jumped = from_leader_state(1.02, (before.pose[0] + 1.0, before.pose[1], before.pose[2]), 1.0, 1.0)
    assert "x moved" in str(observer.sample_problem(jumped, before, limits))
    injected = from_leader_state(1.02, (100.0, -100.0, 0.0), 50.0, 40.0)  # issue 26's injection
    assert "speed" in str(observer.sample_problem(injected, None, limits))
    # claiming the jump with matching rates takes speeds the leader's kind cannot reach
    claimed = from_leader_state(1.02, (before.pose[0] + 1.0, before.pose[1], 0.0), 50.0, 0.0)
    assert "speed" in str(observer.sample_problem(claimed, before, limits))
    assert "not later" in str(observer.sample_problem(before, _sample(1.02), limits))


@pytest.mark.graph
def test_an_implausible_upstream_sample_is_refused_and_counted(domain_id: int) -> None:
    """An upstream neighbour that starts to claim the leader 140 m away (issue 26's injection,
    with fresh stamps): every such sample is refused and counted, and the estimate keeps to
    the honest neighbour's track meanwhile."""
    rig = _Rig(["f1", "f3"], ["f1", "f3"], leader_max_speed_m_s=10.0,
               leader_max_turn_rate_rad_s=100.0)
    try:
        bad = 0
        for k in range(40):
            t_ns = k * 20_000_000
            t = t_ns / 1e9
            rig.estimate("f1", _sample(t))
            if 15 <= k < 25:  # f3 lies
                rig.estimate("f3", from_leader_state(t, (100.0, -100.0, 0.0), 50.0, 40.0))
                bad += 1
            else:
                rig.estimate("f3", _sample(t))
            rig.spin_until(lambda: False, 0.01)
            rig.publish_clock(t_ns)
            assert rig.spin_until(lambda k=k: len(rig.got) > k), f"tick {k} not answered"
            last = rig.got[-1]
            if last.valid and k > 1:
                t_est = convert.stamp_ns(last.header.stamp) / 1e9
                assert abs(last.x - math.sin(t_est)) < 0.05, (k, last.x)
                assert abs(last.y - (1.0 - math.cos(t_est))) < 0.05, (k, last.y)
        assert rig.node.refused_samples == bad
    finally:
        rig.close()


@pytest.mark.graph
def test_with_its_upstream_silent_an_ordered_node_falls_back_to_its_other_neighbours(
        domain_id: int) -> None:
    """Today's handling of a silent source, kept: f1 (upstream) goes silent. Its first missing
    estimate is waited for until the next tick (as the lockstep barrier, giving up on a silent
    robot, then sends it), then never again; once f1 has timed out the observer sums f3 (deeper,
    carried from its stamps: the delay-aware step) rather than coast, and takes f1 back when it
    speaks again."""
    rig = _Rig(["f1", "f3"], ["f1"], neighbour_timeout_s=0.2)
    try:
        def offset(t: float) -> LeaderEstimate:  # f3 claims the leader 0.5 m to the left
            s = _sample(t)
            return from_leader_state(t, (s.pose[0], s.pose[1] + 0.5, s.pose[2]), 1.0, 1.0)

        late = []
        for k in range(80):
            t_ns = k * 20_000_000
            t = t_ns / 1e9
            if not 15 <= k < 40:
                rig.estimate("f1", _sample(t))
            rig.estimate("f3", offset(t - 0.02) if k else offset(0.0))
            rig.spin_until(lambda: False, 0.01)
            rig.publish_clock(t_ns)
            if not rig.spin_until(lambda k=k: len(rig.got) > k, 0.5):
                late.append(k)  # answered once the next tick comes
        assert rig.spin_until(lambda: len(rig.got) >= 79)
        assert late == [15]  # the one tick f1 had spoken for the tick before
        pulled = {round(convert.stamp_ns(m.header.stamp) / 2e7):
                  m.y - (1.0 - math.cos(convert.stamp_ns(m.header.stamp) / 1e9)) for m in rig.got}
        assert abs(pulled[14]) < 1e-6  # f1 alone: f3 (deeper) is not summed
        assert pulled[39] > 0.05  # f1 timed out: f3's estimate pulls
        # f1 back: alone again in the sums, the disagreement decays at exp(-Theta t) (1 s)
        assert abs(pulled[78]) < 0.6 * pulled[39]
        assert all(m.valid for m in rig.got[2:])  # never "no estimate"
    finally:
        rig.close()
