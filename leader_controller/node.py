"""``leader_controller``: the leader's adaptive trajectory tracker (SPEC 2), a thin rclpy wrapper.

Event-driven: every ``odom`` message is answered by one control step, taken once a ``reference``
at least as recent (and at most one reference interval newer) is in; the reference is carried to
the odometry's stamp along its own arc (v_r, omega_r held), so the step does not depend on the
order in which the two arrived. Every answer, a stop included, publishes ``slip_estimate`` stamped
with the odometry's time: the lockstep clock counts those as "answered".
- With ``zoh_compensation`` the law is evaluated half a control period ahead: the command is held
  for one period, so its effect is centred there (robot predicted by its measured twist).
- v_r' (needed by the reversible law) is the finite difference of successive references.
Publishes ``cmd_vel`` (slip-compensated twist), ``slip_estimate`` and ``tracking_error``.
A stale or missing reference, or non-finite or absurd input, stops the robot (zero twist) and says
so (throttled); a message stamped far ahead of the node's clock is ignored (said, throttled).
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from formation_core.adaptation import SlipEvidence, interrupted
from formation_core.kinematics import WheelGeometry, unicycle_step
from formation_core.leader import LeaderMode, believes_unit_slip
from formation_core.steps import LatePoses, leader_step, valid_period
from swarm_ros import cdr, convert, intruders, params, refusals, slip_map, ticks, topics
from swarm_ros.identifier import IdentifierTopics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin


class LeaderController(Node):
    def __init__(self, qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__(params.LEADER_CONTROLLER, **kwargs)
        p = params.declare(self, params.LEADER_CONTROLLER)
        self._mode = LeaderMode(p["mode"])
        self._gains = params.leader_gains(p)
        self._geometry = WheelGeometry(p["wheel_radius_m"], p["half_track_m"])
        self._zoh = bool(p["zoh_compensation"])
        self._timeout_ns = int(p["reference_timeout_s"] * convert.NS_PER_S)
        self._stamped = bool(p["cmd_vel_stamped"])
        self._identify = params.identifier_gains(p)
        self._evidence: SlipEvidence | None = None
        self._late = LatePoses(p["pose_latency_s"], bool(p["pose_stamped_at_measurement"]),
                               self._geometry)
        initial = 1.0 if believes_unit_slip(self._mode) else p["initial_slip_estimate"]
        self.slip_estimate = np.full(2, float(initial))

        self._reference: tuple[int, np.ndarray, float, float] | None = None
        self._pending: tuple[int, np.ndarray, float, float] | None = None  # unanswered odometry
        self._reference_interval_ns = 0
        self._v_r_dot = 0.0
        self._last_odom_ns: int | None = None
        self._period_s = 0.0
        self._warn = Throttle(self.get_logger().warning)
        self._read_once = dict(p)  # as read above, once: nothing re-reads them
        self.add_on_set_parameters_callback(self._on_set)

        self._cmd_pub = self.create_publisher(
            TwistStamped if self._stamped else Twist, topics.CMD_VEL, qos.state
        )
        self._slip_pub = self.create_publisher(Vector3Stamped, topics.SLIP_ESTIMATE, qos.state)
        self._identifier = IdentifierTopics(self, self._identify, qos.state)
        self._map = slip_map.for_controller(self, p, self._identify is not None,
                                            self._gains.slip_bounds, qos.state)
        self._error_pub = self.create_publisher(Vector3Stamped, topics.TRACKING_ERROR, qos.state)
        self._own_odometry = refusals.OwnOdometry(self, p, qos.state)
        # the hot path takes and gives raw CDR (swarm_ros/cdr.py): no message objects per tick
        self.create_subscription(Odometry, topics.REFERENCE, self._on_reference, qos.state,
                                 raw=True)
        self.create_subscription(Odometry, topics.ODOM, self._on_odom, qos.state, raw=True)
        # safe mode: while its odometry or its reference has a second writer, the robot stops
        self._guard = intruders.Guard(self, [topics.ODOM, topics.REFERENCE])

    def _on_set(self, changes: list) -> SetParametersResult:
        """The leader reads its parameters once, at construction: a change at runtime would be
        accepted and ignored, so it is refused, with the reason (setting a parameter to the value
        it has is no change; rclpy's own, such as ``use_sim_time``, rclpy honours)."""
        for change in changes:
            if change.name not in self._read_once:
                continue
            now = self._read_once[change.name]
            value = list(change.value) if isinstance(now, list) and change.value is not None \
                else change.value
            if value != now:
                return SetParametersResult(
                    successful=False, reason=f"{change.name} cannot change while the leader "
                                             "runs: restart with the new value")
        return SetParametersResult(successful=True)

    def _clock_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_reference(self, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_odometry, data, self._warn, "reference")
        if msg is None:
            return
        t_ns, pose, v, w = convert.odometry_values(msg)
        problem = convert.input_problem(msg, self._clock_ns(), pose, v, w)
        if problem is not None:
            self._warn(f"ignoring a reference: {problem}")
            return
        if self._reference is not None:
            if t_ns <= self._reference[0]:
                return  # an older or repeated reference (out-of-order delivery): keep the newest
            dt = (t_ns - self._reference[0]) / convert.NS_PER_S
            self._v_r_dot = (v - self._reference[2]) / dt
            self._reference_interval_ns = t_ns - self._reference[0]
        self._reference = (t_ns, pose, v, w)
        self._try_step()

    def _on_odom(self, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_odometry, data, self._warn, "odometry")
        if msg is None:
            return
        t_ns, pose, v, w = convert.odometry_values(msg)
        problem = convert.stamp_problem(msg, self._clock_ns())
        if problem is not None:  # no answer: an answer stamped so would stand for a tick to come
            self._warn(f"ignoring an odometry: {problem}")
            return
        if not convert.all_plausible(pose, v, w):
            self._stop(self._late.answer_ns(t_ns, self._clock_ns()),
                       "non-finite or absurd odometry: stopping")
            return
        if self._own_odometry.refused(t_ns / convert.NS_PER_S, pose, v, w):
            return  # not answered: the robot is not steered by it
        if self._late.late:  # a pose measured earlier: carried to now, answered now
            t_s, pose, v, w = self._late.to_now(t_ns / convert.NS_PER_S,
                                                self._clock_ns() / convert.NS_PER_S, pose, v, w,
                                                self.slip_estimate)
            t_ns = int(round(t_s * convert.NS_PER_S))
        ref = self._reference
        age_ns = t_ns - (ref[0] if ref is not None else 0)
        stop = ("an input has an unexpected publisher: stopping (safe mode)" if self._guard.active
                else "no fresh reference: stopping" if age_ns > self._timeout_ns else None)
        if stop is not None:  # safe mode (an intruder is said by the guard too)
            self._stop(t_ns, stop)
            self._pending = None
            self._last_odom_ns = None
            return
        self._pending = (t_ns, pose, v, w)
        self._try_step()

    def _try_step(self) -> None:
        """Answer the pending odometry once a reference at least as recent is in (at most one
        reference interval newer), so the step does not depend on message order."""
        if self._pending is None or self._reference is None:
            return
        t_ns, pose, v, w = self._pending
        lead_ns = self._reference[0] - t_ns
        if lead_ns < 0 and not ticks.on_system_time(self):
            return  # this instant's reference is on its way (on system time: carried to now)
        self._pending = None
        if lead_ns > self._reference_interval_ns:
            self._stop(t_ns, "odometry from before the reference began: holding still")
            return
        self._step(t_ns, pose, v, w)

    def _stop(self, t_ns: int, reason: str) -> None:
        """Answer an odometry with a zero twist (and the unchanged slip estimate). The wheels
        held from now on are not the step's: the slip identifier starts its evidence afresh."""
        self._warn(reason)
        self._evidence = interrupted(self._evidence)
        self._publish_command(t_ns, 0.0, 0.0)
        self._slip_pub.publish(convert.vector3_cdr(t_ns, self.slip_estimate))

    def _step(self, t_ns: int, pose: np.ndarray, v: float, w: float) -> None:
        assert self._reference is not None
        ref_t, ref_pose, v_r, w_r = self._reference
        dt = 0.0
        if self._last_odom_ns is not None:
            dt = (t_ns - self._last_odom_ns) / convert.NS_PER_S
            if valid_period(dt):
                self._period_s = dt
        self._last_odom_ns = t_ns
        ref_now = unicycle_step(ref_pose, v_r, w_r, (t_ns - ref_t) / convert.NS_PER_S)
        step = leader_step(
            self.slip_estimate, pose, v, w, ref_now, v_r, w_r, self._v_r_dot, gains=self._gains,
            mode=self._mode, geometry=self._geometry,
            horizon_s=0.5 * self._period_s if self._zoh else 0.0, dt_s=dt, adapt=True,
            identify=self._identify, evidence=self._late.evidence(self._evidence),
            measured_pose=self._late.measured_pose, measured_dt_s=self._late.measured_interval_s,
            slip_map=None if self._map is None else self._map.inputs(t_ns / convert.NS_PER_S,
                                                                       0.5 * self._period_s))
        if not step.finite():
            self._stop(t_ns, "law produced a non-finite command: stopping")
            return
        self._publish_command(t_ns, step.v_command, step.omega_command)
        self._identifier.publish(t_ns, step.evidence)  # before slip_estimate: lockstep's "answered"
        if self._map is not None:
            self._map.after(step, t_ns)
        self._slip_pub.publish(convert.vector3_cdr(t_ns, step.next_slip_estimate))
        self._error_pub.publish(convert.vector3_cdr(t_ns, step.error))
        self.slip_estimate = step.next_slip_estimate
        self._evidence = step.evidence

    def _publish_command(self, t_ns: int, v: float, w: float) -> None:
        self._cmd_pub.publish(convert.twist_cdr(v, w, self._stamped, t_ns))
        self._late.sent(t_ns / convert.NS_PER_S, v, w)
        self._own_odometry.publish(t_ns)  # the count, if it rose


def main(args: list[str] | None = None) -> None:
    spin(LeaderController, args, qos=DEFAULT_QOS)
