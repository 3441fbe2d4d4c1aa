"""``safety_filter``: keeps robot i clear of the others (formation_core/safety.py), a thin rclpy
wrapper between the robot's controller and its plant.

Bringup remaps the controller's ``cmd_vel`` to ``cmd_vel_nominal``; this node publishes the
filtered command on ``cmd_vel`` (the same type: Twist, or TwistStamped with ``cmd_vel_stamped``).
Inputs: the controller's ``cmd_vel_nominal`` and ``slip_estimate`` (stamped with the odometry
time it answers, carrying the mu_hat the command was compensated with), the robot's own ``odom``,
every other follower's ``/<j>/odom`` (the neighbours' positions are sensed through the same
localization the laws use) and the robot's own ``leader_estimate``: the leader, the frame of the
split and an obstacle like the others, is known only through this follower's observer, so no
follower hears the leader's topics unless its observer is pinned (global information the
distributed design does not use).

Each controller answer is filtered once the node has, for its stamp t: the command and its
``slip_estimate`` (paired in arrival order: a controller publishes one of each per answer, the
command first), its own odometry of t, and every other robot's odometry of t or later (the same
data every robot's filter uses, so the split between two robots adds up exactly); a robot silent
for ``neighbour_timeout_s`` is taken at its last pose, one never heard is left out. The result
does not depend on message order. The command is turned into the motion it gives (with the wheels'
response measured from the last command sent and the odometry's twist that followed it, or, until
that is known, the controller's mu_hat), filtered, and turned back; when no constraint binds the
nominal command goes out unchanged. Every answer also publishes ``safety`` (Vector3Stamped, stamped t:
x = distance to the nearest robot [m] or -1 for none, y = constraints acting (those the nominal
command violates), z = |u - u_nom| [m/s]): the lockstep clock counts those as "answered".

The filter's parameters (``min_separation_m``, ``lookahead_m``, ``gamma``, ``sensing_radius_m``,
``keep_right``) can be set while it runs; bad values are refused by the set-parameters callback.
"""
from __future__ import annotations

import collections
import functools
import math
from typing import Any

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

from formation_core.kinematics import WheelGeometry
from formation_core.safety import (
    Neighbour,
    SafetyError,
    WheelResponse,
    command_twist,
    expected_twist,
    frame_velocity,
    safety_filter,
    wheel_speeds,
)
from swarm_ros import cdr, convert, params, topics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin

HISTORY = 64  # odometry samples kept per robot (about 1.3 s at 50 Hz)
MAX_GAP_NS = 100_000_000  # a longer gap between answers does not measure the wheels' response

Sample = tuple[int, np.ndarray, float, float]  # (stamp [ns], pose, v, omega)


def _names(values: list[str]) -> list[str]:
    return [str(n).strip() for n in values if str(n).strip()]


class SafetyFilter(Node):
    def __init__(self, qos: NodeQoS = DEFAULT_QOS, **kwargs: Any) -> None:
        super().__init__(params.SAFETY_FILTER, **kwargs)
        p = params.declare(self, params.SAFETY_FILTER)
        self._p = dict(p)
        self._params = params.safety_params(p)
        self._geometry = WheelGeometry(p["wheel_radius_m"], p["half_track_m"])
        self._stamped = bool(p["cmd_vel_stamped"])
        self._timeout_ns = int(round(p["neighbour_timeout_s"] * convert.NS_PER_S))
        self._self = self.get_namespace().strip("/")
        cooperative = [n for n in _names(p["robots"]) if n != self._self]
        uncooperative = [n for n in _names(p["uncooperative"]) if n != self._self]
        self._others = {n: True for n in cooperative} | {n: False for n in uncooperative}
        self._frame = str(p["frame_robot"])
        self._odom: dict[str, collections.deque[Sample]] = {
            n: collections.deque(maxlen=HISTORY) for n in [self._self, *self._others]}
        self._commands: collections.deque[tuple[float, float]] = collections.deque(maxlen=HISTORY)
        self._slips: collections.deque[tuple[int, np.ndarray]] = collections.deque(maxlen=HISTORY)
        self._first_ns: int | None = None
        self._response = WheelResponse()
        self._last_out: tuple[int, float, float] | None = None  # (stamp, v, omega) last sent
        self._silent: set[str] = set()
        self.infeasible = 0
        self._warn = Throttle(self.get_logger().warning)
        self.add_on_set_parameters_callback(self._on_set)

        self._cmd_pub = self.create_publisher(
            TwistStamped if self._stamped else Twist, topics.CMD_VEL, qos.state)
        self._safety_pub = self.create_publisher(Vector3Stamped, topics.SAFETY, qos.state)
        self.create_subscription(TwistStamped if self._stamped else Twist, topics.CMD_VEL_NOMINAL,
                                 self._on_command, qos.state)
        self.create_subscription(Vector3Stamped, topics.SLIP_ESTIMATE, self._on_slip, qos.state)
        self.create_subscription(Odometry, topics.ODOM, functools.partial(self._on_odom, self._self),
                                 qos.state)
        # the leader (the split's frame) is known to a follower only through its own observer's
        # estimate: no follower hears the leader's own topics unless its observer is pinned
        self._no_estimate_ns = -1
        for name in self._others:
            if name == self._frame:
                self.create_subscription(LeaderEstimateMsg, topics.LEADER_ESTIMATE,
                                         self._on_estimate, qos.state, raw=True)
                continue
            self.create_subscription(Odometry, topics.qualified(name, topics.ODOM),
                                     functools.partial(self._on_odom, name), qos.state)

    # -- parameters -----------------------------------------------------------------------

    def _on_set(self, changes: list) -> SetParametersResult:
        proposed = dict(self._p)
        for change in changes:
            if (change.name not in params.SAFETY_LIVE and change.name in self._p
                    and change.value != self._p[change.name]):
                return SetParametersResult(successful=False,
                                           reason=f"{change.name} cannot change while running")
            proposed[change.name] = change.value
        try:
            updated = params.safety_params(proposed)
        except (SafetyError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._p, self._params = proposed, updated
        return SetParametersResult(successful=True)

    # -- callbacks ------------------------------------------------------------------------

    def _on_command(self, msg: Twist | TwistStamped) -> None:
        self._commands.append(convert.twist_values(msg))
        self._try_answer()

    def _on_slip(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        self._slips.append((convert.stamp_ns(msg.header.stamp), np.array([v.x, v.y])))
        self._try_answer()

    def _on_odom(self, name: str, msg: Odometry) -> None:
        t_ns, pose, v, w = convert.odometry_state(msg)
        if not convert.all_finite(pose, v, w):
            self._warn(f"ignoring non-finite odometry of {name}")
            return
        history = self._odom[name]
        if history and t_ns <= history[-1][0]:
            return  # an older or repeated sample (out-of-order delivery): keep the newest
        history.append((t_ns, pose, v, w))
        self._try_answer()

    def _on_estimate(self, data: bytes) -> None:
        """The leader as this follower's observer estimates it, taken as the leader's odometry."""
        msg = convert.decoded(cdr.decode_estimate, data, self._warn, "leader estimate")
        if msg is None:
            return
        if cdr.is_no_estimate(msg):  # the leader is unknown at this tick: left out of it
            self._no_estimate_ns = max(self._no_estimate_ns, msg.stamp_ns)
            self._try_answer()
            return
        est = cdr.leader_estimate(msg)
        if est is None or not convert.all_finite(est.pose, est.v, est.omega):
            self._warn("ignoring a malformed or non-finite leader estimate")
            return
        history = self._odom[self._frame]
        t_ns = int(round(est.stamp_s * convert.NS_PER_S))
        if history and t_ns <= history[-1][0]:
            return
        history.append((t_ns, np.asarray(est.pose, dtype=float), float(est.v), float(est.omega)))
        self._try_answer()

    # -- the step -------------------------------------------------------------------------

    def _try_answer(self) -> None:
        while self._commands and self._slips:
            t_ns = self._slips[0][0]
            own = self._sample(self._self, t_ns)
            if own is None:
                return  # our own odometry of t is on its way
            others = {}
            for name in self._others:
                sample = self._sample(name, t_ns)
                if sample is None:
                    if name == self._frame and self._no_estimate_ns >= t_ns:
                        continue  # no estimate of the leader at t: it is left out
                    if not self._gone(name, t_ns):
                        return  # this robot's odometry of t is on its way
                    continue
                others[name] = sample
            v_cmd, w_cmd = self._commands.popleft()
            _, slip = self._slips.popleft()
            self._answer(t_ns, own, others, v_cmd, w_cmd, slip)

    def _sample(self, name: str, t_ns: int) -> Sample | None:
        """The first sample of ``name`` stamped t or later; its last one when it is silent."""
        history = self._odom[name]
        for sample in history:
            if sample[0] >= t_ns:
                return sample
        if history and t_ns - history[-1][0] > self._timeout_ns:
            if name not in self._silent:
                self._silent.add(name)
                self.get_logger().warning(f"{name} silent for over {self._timeout_ns / 1e9:.1f} s: "
                                          "taken at its last pose")
            return history[-1]
        return None

    def _gone(self, name: str, t_ns: int) -> bool:
        """A robot never heard, once we have answered for ``neighbour_timeout_s``: left out."""
        if self._odom[name]:
            return False
        if self._first_ns is None:
            self._first_ns = t_ns
        return t_ns - self._first_ns > self._timeout_ns

    def _answer(self, t_ns: int, own: Sample, others: dict[str, Sample], v_cmd: float,
                w_cmd: float, slip: np.ndarray) -> None:
        if self._first_ns is None:
            self._first_ns = t_ns
        for name, sample in others.items():
            if sample[0] >= t_ns - self._timeout_ns:
                self._silent.discard(name)
        pose = own[1]
        neighbours = [Neighbour((float(s[1][0]), float(s[1][1]), float(s[1][2])), s[2], s[3],
                                self._others[name]) for name, s in others.items()]
        frame_sample = own if self._frame == self._self else others.get(self._frame)
        frame = (frame_velocity(frame_sample[1], frame_sample[2]) if frame_sample is not None
                 else np.zeros(2))
        if not (convert.all_finite(v_cmd, w_cmd, slip) and np.all(slip > 0.0)):
            self._warn("non-finite nominal command or slip estimate: stopping")
            self._last_out = (t_ns, 0.0, 0.0)
            self._publish(t_ns, 0.0, 0.0, (-1.0, 0.0, 0.0))
            return
        # the motion the command gives: from the wheels' measured response where there is one,
        # else from the controller's own slip estimate
        if self._last_out is not None and 0 < t_ns - self._last_out[0] <= MAX_GAP_NS:
            self._response = self._response.updated(
                wheel_speeds(*self._last_out[1:], self._geometry),
                wheel_speeds(own[2], own[3], self._geometry))
        slip = self._response.slip(slip)
        v_exp, w_exp = expected_twist(v_cmd, w_cmd, slip, self._geometry)
        result = safety_filter(pose, v_exp, w_exp, neighbours, frame, self._params)
        if not result.feasible:
            self.infeasible += 1
            self._warn("no command meets every separation constraint (robots already too close): "
                       "least relaxation used")
        v_out, w_out = v_cmd, w_cmd  # nothing violated: the nominal command, bit for bit
        if result.violated:
            v_out, w_out = command_twist(result.v, result.omega, slip, self._geometry)
        if not convert.all_finite(v_out, w_out):
            self._warn("filter produced a non-finite command: stopping")
            v_out, w_out = 0.0, 0.0
        self._last_out = (t_ns, v_out, w_out)
        nearest = result.min_distance_m if math.isfinite(result.min_distance_m) else -1.0
        self._publish(t_ns, v_out, w_out, (nearest, float(result.violated), result.correction_m_s))

    def _publish(self, t_ns: int, v: float, w: float, report: tuple[float, float, float]) -> None:
        self._cmd_pub.publish(convert.twist(v, w, self._stamped, t_ns))
        self._safety_pub.publish(convert.vector3(t_ns, report))


def main(args: list[str] | None = None) -> None:
    spin(SafetyFilter, args, qos=DEFAULT_QOS)
