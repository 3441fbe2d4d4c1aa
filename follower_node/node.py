"""``follower_node``: holds follower i's place in the formation (SPEC 4), a thin rclpy wrapper.

Uses only its own ``odom`` and its own observer's ``leader_estimate``. Each odometry message is
answered by the first estimate at least as recent and at most one estimate interval newer (carried
back to the odometry's stamp), so the step does not depend on message order; with the graph's tick
timing the two have equal stamps, and a driver's off-tick odometry waits at most one interval. On
system time (no /clock: a hardware driver stamps when it measures, off any tick) it waits for
nothing: the newest estimate, carried forward to the odometry's stamp, answers it at once.
Safe mode: an estimate older than ``estimate_timeout_s``, or the observer's "no estimate" marker,
stops the robot (zero twist, said once) until an estimate arrives again. Every answer, a stop
included, publishes ``slip_estimate`` stamped with the odometry's time (the lockstep clock's
"answered").
Bad input (a non-finite or absurd value, a malformed estimate, a stamp far ahead of the node's
clock) is said (throttled) and ignored; a bad odometry value stops the robot.

Parameters ``offset_x_m``, ``offset_y_m``, ``offset_frame``, ``mode`` and the gains can be set while
it runs (``swarm formation``); bad values are refused by the set-parameters callback.
Publishes ``cmd_vel``, ``slip_estimate``, ``formation_error`` (x_e, y_e, theta_e to the target) and
``formation_offset`` (the offset in use, in the world frame, so that bags judge formation changes).
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

from formation_core.adaptation import SlipEvidence, interrupted
from formation_core.follower import FollowerMode, OffsetFrame, formation_target
from formation_core.kinematics import WheelGeometry
from formation_core.observer import LeaderEstimate
from formation_core.steps import LatePoses, follower_step, valid_period
from swarm_ros import cdr, convert, intruders, params, refusals, slip_map, ticks, topics
from swarm_ros.identifier import IdentifierTopics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin

LIVE = ("offset_x_m", "offset_y_m", "offset_frame", "mode", "k1", "k2", "k3",
        "adaptation_gain_left", "adaptation_gain_right")


class FollowerNode(Node):
    def __init__(self, qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__(params.FOLLOWER, **kwargs)
        p = params.declare(self, params.FOLLOWER)
        self._p = dict(p)
        self._apply(p)
        self._geometry = WheelGeometry(p["wheel_radius_m"], p["half_track_m"])
        self._zoh = bool(p["zoh_compensation"])
        self._timeout_s = float(p["estimate_timeout_s"])
        self._stamped = bool(p["cmd_vel_stamped"])
        self._adapt_max_error_m = float(p["adaptation_max_error_m"])
        self._identify = params.identifier_gains(p)
        self._evidence: SlipEvidence | None = None
        self._late = LatePoses(p["pose_latency_s"], bool(p["pose_stamped_at_measurement"]),
                               self._geometry)
        initial = 1.0 if self._mode is FollowerMode.FIXED else p["initial_slip_estimate"]
        self.slip_estimate = np.full(2, float(initial))
        self._estimate: LeaderEstimate | None = None
        self._estimate_interval_s = 0.0  # how far back an estimate may answer an odometry
        self._no_estimate_s = -math.inf  # latest tick the observer said it had no estimate
        self._pending: tuple[float, np.ndarray, float, float] | None = None
        self._last_step_s: float | None = None
        self._period_s = 0.0
        self._holding = False
        self._warn = Throttle(self.get_logger().warning)
        self.add_on_set_parameters_callback(self._on_set)

        self._cmd_pub = self.create_publisher(
            TwistStamped if self._stamped else Twist, topics.CMD_VEL, qos.state
        )
        self._slip_pub = self.create_publisher(Vector3Stamped, topics.SLIP_ESTIMATE, qos.state)
        self._identifier = IdentifierTopics(self, self._identify, qos.state)
        self._map = slip_map.for_controller(self, p, self._identify is not None,
                                            self._gains.slip_bounds, qos.state)
        self._error_pub = self.create_publisher(Vector3Stamped, topics.FORMATION_ERROR, qos.state)
        self._own_odometry = refusals.OwnOdometry(self, p, qos.state)
        self._offset_pub = self.create_publisher(Vector3Stamped, topics.FORMATION_OFFSET,
                                                 qos.state)
        # the hot path takes and gives raw CDR (swarm_ros/cdr.py): no message objects per tick
        self.create_subscription(LeaderEstimateMsg, topics.LEADER_ESTIMATE, self._on_estimate, qos.state,
                                 raw=True)
        self.create_subscription(Odometry, topics.ODOM, self._on_odom, qos.state, raw=True)
        # anti-windup: on a tick where the safety filter changed the command, the plant did not do
        # what the law asked, and the gap is not slip: the estimate is not updated from it
        self._filter_acted_ns = -1
        # safe mode: while its odometry or its estimate has a second writer, the robot holds still
        self._guard = intruders.Guard(self, [topics.ODOM, topics.LEADER_ESTIMATE])
        if p["safety_filtered"]:
            self.create_subscription(Vector3Stamped, topics.SAFETY, self._on_safety, qos.state)

    # -- parameters -----------------------------------------------------------------------

    def _apply(self, p: dict) -> None:
        self._gains = params.follower_gains(p)
        self._mode = FollowerMode(p["mode"])
        self._offset = (float(p["offset_x_m"]), float(p["offset_y_m"]))
        self._frame = OffsetFrame(p["offset_frame"])

    def _on_set(self, changes: list) -> SetParametersResult:
        proposed = dict(self._p)
        for change in changes:
            if (change.name not in LIVE and change.name in self._p
                    and change.value != self._p[change.name]):
                return SetParametersResult(successful=False,
                                           reason=f"{change.name} cannot change while running")
            proposed[change.name] = change.value
        try:
            for key in ("offset_x_m", "offset_y_m", "k1", "k2", "k3", "adaptation_gain_left",
                        "adaptation_gain_right"):
                if not math.isfinite(float(proposed[key])):
                    raise ValueError(f"{key} must be finite, got {proposed[key]!r}")
            previous_mode = self._mode
            self._apply(proposed)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self._mode is FollowerMode.FIXED and previous_mode is not FollowerMode.FIXED:
            self.slip_estimate = np.ones(2)
        self._p = proposed
        return SetParametersResult(successful=True)

    # -- callbacks ------------------------------------------------------------------------

    def _clock_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_estimate(self, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_estimate, data, self._warn, "leader estimate")
        if msg is None:
            return
        problem = convert.stamp_problem(msg, self._clock_ns())
        if problem is not None:  # taken, it would hold every true estimate back as older
            self._warn(f"ignoring a leader estimate: {problem}")
            return
        if cdr.is_no_estimate(msg):  # the observer knows nothing at this tick: hold still
            self._no_estimate_s = msg.stamp_ns / convert.NS_PER_S
            self._try_step()
            return
        est = cdr.leader_estimate(msg)
        if est is None or not convert.all_plausible(est.pose, est.v, est.omega, est.pose_rate, est.v_rate,
                                                    est.omega_rate):
            self._warn("ignoring a malformed, non-finite or absurd leader estimate")
            return
        if self._estimate is not None:
            if est.stamp_s <= self._estimate.stamp_s:
                return  # an older or repeated estimate (out-of-order delivery): keep the newest
            self._estimate_interval_s = est.stamp_s - self._estimate.stamp_s
        self._estimate = est
        self._try_step()

    def _on_safety(self, msg: Vector3Stamped) -> None:
        if msg.vector.y > 0:
            self._filter_acted_ns = max(self._filter_acted_ns, convert.stamp_ns(msg.header.stamp))

    def _on_odom(self, data: bytes) -> None:
        msg = convert.decoded(cdr.decode_odometry, data, self._warn, "odometry")
        if msg is None:
            return
        t_ns, pose, v, w = convert.odometry_values(msg)
        t = t_ns / convert.NS_PER_S
        problem = convert.stamp_problem(msg, self._clock_ns())
        if problem is not None:  # no answer: an answer stamped so would stand for a tick to come
            self._warn(f"ignoring an odometry: {problem}")
            return
        if not convert.all_plausible(pose, v, w):
            self._warn("non-finite or absurd odometry: stopping")
            self._hold(self._late.answer_ns(t_ns, self._clock_ns()), False)
            return
        if self._own_odometry.refused(t, pose, v, w):
            return  # not answered: the robot is not steered by it
        if self._late.late:  # a pose measured earlier: carried to now, answered now
            t, pose, v, w = self._late.to_now(t, self._clock_ns() / convert.NS_PER_S, pose, v, w,
                                              self.slip_estimate)
            t_ns = int(round(t * convert.NS_PER_S))
        self._pending = (t, pose, v, w)
        est = self._estimate
        if self._guard.active:  # an intruder on an input: hold still (said by the guard)
            self._hold(t_ns, False)
            return
        if est is not None and t - est.stamp_s > self._timeout_s:
            self._hold(t_ns, True)
            return
        self._try_step()  # before the first estimate the odometry waits (the robot stands still)

    def _hold(self, t_ns: int, say: bool) -> None:
        """Answer the pending odometry with a stop: the safe mode of a follower cut off from the
        leader (no estimate, or a stale one)."""
        if say and not self._holding:
            self.get_logger().warning(
                "no fresh leader estimate: stopping (safe mode) until one arrives")
            self._holding = True
        self._pending = None
        self._last_step_s = None
        self._evidence = interrupted(self._evidence)  # the wheels held now are not the step's
        self._publish_command(t_ns, 0.0, 0.0)
        self._slip_pub.publish(convert.vector3_cdr(t_ns, self.slip_estimate))

    def _try_step(self) -> None:
        if self._pending is None:
            return
        t, pose, v, w = self._pending
        est_s = self._estimate.stamp_s if self._estimate is not None else -math.inf
        if self._no_estimate_s >= t and self._no_estimate_s > est_s:
            self._hold(int(round(t * convert.NS_PER_S)), self._estimate is not None)
            self._estimate = None
            return
        if self._estimate is None:
            return
        lead = self._estimate.stamp_s - t
        if lead < 0.0 and not ticks.on_system_time(self):
            return  # the estimate for this instant is on its way
        # on system time no tick pairs an odometry with an estimate (a driver stamps when it
        # measures): the newest estimate answers at once, carried to the odometry's stamp
        if lead > self._estimate_interval_s + 1e-9:
            # an odometry from before the estimates began: nothing to answer it with
            self._hold(int(round(t * convert.NS_PER_S)), False)
            return
        self._pending = None
        if self._holding:
            self.get_logger().info("leader estimate back: holding formation again")
            self._holding = False
        self._step(t, pose, v, w, self._estimate.carried_to(t))

    def _step(self, t: float, pose: np.ndarray, v: float, w: float, est: LeaderEstimate) -> None:
        t_ns = int(round(t * convert.NS_PER_S))
        dt = 0.0
        if self._last_step_s is not None:
            dt = t - self._last_step_s
            if valid_period(dt):
                self._period_s = dt
        self._last_step_s = t
        target = formation_target(est, self._offset, self._frame)
        # anti-windup: where the safety filter changed the period's command, the gap is not slip
        overridden = self._filter_acted_ns >= t_ns - int(round(dt * convert.NS_PER_S))
        step = follower_step(
            self.slip_estimate, pose, v, w, target.pose, target.v, target.omega,
            gains=self._gains, mode=self._mode, geometry=self._geometry,
            horizon_s=0.5 * self._period_s if self._zoh else 0.0, dt_s=dt,
            adapt=not overridden, max_error_m=self._adapt_max_error_m,
            identify=self._identify, evidence=self._late.evidence(self._evidence),
            measured_pose=self._late.measured_pose, measured_dt_s=self._late.measured_interval_s,
            slip_map=None if self._map is None else self._map.inputs(t, 0.5 * self._period_s))
        if not step.finite():
            self._warn("law produced a non-finite command: stopping")
            self._hold(t_ns, False)
            return
        self._publish_command(t_ns, step.v_command, step.omega_command)
        self._identifier.publish(t_ns, step.evidence)  # before slip_estimate: lockstep's "answered"
        if self._map is not None:
            self._map.after(step, t_ns)
        self._slip_pub.publish(convert.vector3_cdr(t_ns, step.next_slip_estimate))
        self._error_pub.publish(convert.vector3_cdr(t_ns, step.error))
        self._offset_pub.publish(convert.vector3_cdr(t_ns, target.offset_world))
        self.slip_estimate = step.next_slip_estimate
        self._evidence = step.evidence

    def _publish_command(self, t_ns: int, v: float, w: float) -> None:
        self._cmd_pub.publish(convert.twist_cdr(v, w, self._stamped, t_ns))
        self._late.sent(t_ns / convert.NS_PER_S, v, w)
        self._own_odometry.publish(t_ns)  # the count, if it rose


def main(args: list[str] | None = None) -> None:
    spin(FollowerNode, args, qos=DEFAULT_QOS)
