"""``sim_robot``: a slipping differential-drive plant publishing odometry on simulated time.

Topics (relative to the robot's namespace):
- subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``cmd_vel_stamped``) and
  ``/clock`` (every tick: the plant integrates up to each tick's time);
- publishes, at ``rate_hz``,
  ``odom`` (nav_msgs/Odometry: the localization-grade pose in ``world_frame`` and the actual body
  twist in ``<robot>/base_link``: what motion capture or a localization filter gives a real robot,
  and what the laws use),
  ``wheel_odom`` (nav_msgs/Odometry: encoder odometry, dead-reckoned from the wheel speeds as
  spun with the no-slip model, in ``<robot>/odom``: what a real driver's encoders give; it cannot
  see slip and drifts, see docs/drivers.md) and ``slip_true`` (the true slip ratios);
- publishes on ``/tf`` (tf2_msgs/TFMessage), with each odometry, the robot's two transforms as
  REP 105 lays them out: ``<robot>/odom -> <robot>/base_link`` from the wheel odometry (what
  diff_drive_controller publishes) and ``world_frame -> <robot>/odom`` from the pose source, so
  that ``world_frame -> <robot>/base_link`` through them is the ``odom`` pose (a frame has one
  parent in tf2: the pose source moves the odom frame, as a localization node does).

Slip may vary in time and space (``slip_ramp``, ``slip_patches``: see formation_core/slip.py),
and the published pose may be noisy and late (``pose_noise_m``, ``heading_noise_rad``,
``measurement_delay_s``: the pose of t - delay, stamped t, as a localization source that does not
know its own latency); then the exact pose goes out on ``ground_truth`` too, which the metrics
use and no controller reads. ``wheel_odom`` and ``slip_true`` are always exact and current.

A command is turned into wheel speeds by the no-slip inverse, limited to
``max_wheel_speed_rad_s`` (both wheels scaled alike, keeping the curvature), and applied from the
moment it arrives until the next one; after ``command_timeout_s`` without a command the wheels stop.
Non-finite commands are ignored and counted.
"""
from __future__ import annotations

import collections
import math

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage

from formation_core.kinematics import (
    ConstantSlip,
    PlantState,
    SlipField,
    WheelGeometry,
    body_to_wheels,
    clamp_wheel_speeds,
    integrate_plant,
)
from formation_core.slip import slip_field as varying_slip
from swarm_ros import cdr, convert, intruders, params, ticks, topics
from swarm_ros.qos import DEFAULT as DEFAULT_QOS
from swarm_ros.qos import NodeQoS
from swarm_ros.runtime import Throttle, spin

NO_SLIP = ConstantSlip(1.0, 1.0)


def _command_values_stamped(data: bytes) -> tuple[float, float]:
    m = cdr.decode_twist_stamped(data)
    return m.v, m.omega


class SimRobot(Node):
    def __init__(self, slip_field: SlipField | None = None,
                 clock_hub: ticks.ClockHub | None = None, qos: NodeQoS = DEFAULT_QOS, **kwargs) -> None:
        super().__init__(params.SIM_ROBOT, **kwargs)
        p = params.declare(self, params.SIM_ROBOT)
        self._geometry = WheelGeometry(
            p["wheel_radius_m"], p["half_track_m"], p["max_wheel_speed_rad_s"]
        )
        self._slip = slip_field or varying_slip(
            p["slip_left"], p["slip_right"], p["slip_ramp"], p["slip_patches"])
        # constant slip and constant wheel speeds: one exact arc per interval is exact
        self._substep_s = (math.inf if isinstance(self._slip, ConstantSlip)
                           else p["max_substep_s"])
        self._noise = (p["pose_noise_m"], p["heading_noise_rad"])
        self._rng = np.random.default_rng(int(p["noise_seed"]))
        self._delay_ns = int(round(p["measurement_delay_s"] * convert.NS_PER_S))
        self._stamp_measurement = bool(p["stamp_measurement"])
        self._history: collections.deque = collections.deque()  # (t_ns, pose, v, omega)
        self._timeout_ns = int(p["command_timeout_s"] * convert.NS_PER_S)
        self._period_ns = convert.period_ns(p["rate_hz"])
        self._frame = p["world_frame"]
        robot = self.get_namespace().strip("/") or self.get_name()
        self._child_frame = f"{robot}/base_link"
        self._stamped = p["cmd_vel_stamped"]

        pose0 = np.array([p["initial_x_m"], p["initial_y_m"], p["initial_theta_rad"]])
        self._state = PlantState(pose=pose0, time_s=0.0)
        # encoder odometry starts at the origin of the robot's own odom frame (REP-105)
        self._encoder = PlantState(pose=np.zeros(3), time_s=0.0)
        self._odom_frame = f"{robot}/odom"
        self._now_ns: int | None = None
        self._next_odom_ns = 0
        self._wheels = np.zeros(2)
        self._last_command_ns: int | None = None
        self.rejected_commands = 0
        self.limited_commands = 0
        self._warn_bad = Throttle(self.get_logger().warning)

        self._odom_pub = self.create_publisher(Odometry, topics.ODOM, qos.state)
        self._wheel_odom_pub = self.create_publisher(Odometry, topics.WHEEL_ODOM, qos.state)
        # with imperfect sensing, the truth goes out separately (for metrics, never for control)
        self._truth_pub = (self.create_publisher(Odometry, topics.GROUND_TRUTH, qos.state)
                           if self._delay_ns > 0 or any(self._noise) else None)
        self._slip_pub = self.create_publisher(Vector3Stamped, topics.SLIP_TRUE, qos.state)
        self._robot = robot
        self._tf_pub = self.create_publisher(TFMessage, topics.TF, qos.state)
        # the hot path takes and gives raw CDR (swarm_ros/cdr.py): no message objects per tick
        self.create_subscription(
            TwistStamped if self._stamped else Twist, topics.CMD_VEL, self._on_command, qos.state,
            raw=True,
        )
        ticks.subscribe(self, self._on_clock, clock_hub, qos.clock_ticks)
        # safe mode: while cmd_vel has a writer besides its controller, no command is obeyed
        self._guard = intruders.Guard(self, [topics.CMD_VEL])

    # -- callbacks -------------------------------------------------------------------------

    def _on_clock(self, msg: Clock) -> None:
        problem = convert.clock_problem(msg.clock, -1 if self._now_ns is None else self._now_ns)
        if problem:
            self._warn_bad(f"ignoring a /clock tick: {problem}")
            return
        now_ns = convert.stamp_ns(msg.clock)
        if self._now_ns is not None and now_ns <= self._now_ns:
            return  # a repeated or backwards tick: the plant never integrates backwards
        self._now_ns = now_ns
        if (
            self._last_command_ns is not None
            and now_ns - self._last_command_ns > self._timeout_ns
            and np.any(self._wheels)
        ):
            self._advance(self._last_command_ns + self._timeout_ns)
            self._wheels = np.zeros(2)
        self._advance(now_ns)
        if now_ns >= self._next_odom_ns:
            self._publish(now_ns)
            self._next_odom_ns = (now_ns // self._period_ns + 1) * self._period_ns

    def _on_command(self, data: bytes) -> None:
        command = convert.decoded(_command_values_stamped if self._stamped else cdr.decode_twist,
                                  data, self._warn_bad, "cmd_vel")
        if command is None:
            self.rejected_commands += 1
            return
        v, omega = command
        if not convert.all_plausible(v, omega):
            self.rejected_commands += 1
            self._warn_bad(f"ignoring non-finite cmd_vel (v={v}, omega={omega})")
            return
        if self._now_ns is None:
            return  # the simulation has not started: nothing to apply the command to yet
        self._advance(self._now_ns)
        if self._guard.active:  # safe mode: an intruder writes cmd_vel too; the robot stands
            self.rejected_commands += 1
            v = omega = 0.0
        wheels, limited = clamp_wheel_speeds(
            body_to_wheels(v, omega, self._geometry), self._geometry.max_wheel_speed_rad_s
        )
        self.limited_commands += int(limited)
        self._wheels = wheels
        self._last_command_ns = self._now_ns

    # -- helpers ---------------------------------------------------------------------------

    def _advance(self, t_ns: int) -> None:
        until_s = t_ns / convert.NS_PER_S
        self._state = integrate_plant(
            self._state, self._wheels, self._slip, self._geometry, until_s, self._substep_s,
        )
        # the encoders count the wheels' turns: slip is invisible to them (mu = 1)
        self._encoder = integrate_plant(
            self._encoder, self._wheels, NO_SLIP, self._geometry, until_s, until_s + 1.0,
        )

    def _publish(self, t_ns: int) -> None:
        s = self._state
        measured_ns, pose, v, omega = self._measured(t_ns)
        # raw CDR (swarm_ros/cdr.py): the same bytes as the messages, without building them;
        # stamped when the pose was measured, or when it goes out (a source blind to its latency)
        self._odom_pub.publish(convert.odometry_cdr(
            measured_ns if self._stamp_measurement else t_ns, pose, v, omega, self._frame,
            self._child_frame))
        if self._truth_pub is not None:
            self._truth_pub.publish(
                convert.odometry_cdr(t_ns, s.pose, s.v, s.omega, self._frame, self._child_frame))
        e = self._encoder
        self._wheel_odom_pub.publish(
            convert.odometry_cdr(t_ns, e.pose, e.v, e.omega, self._odom_frame, self._child_frame))
        mu = self._slip.ratios(s.time_s, s.pose[0], s.pose[1])
        self._slip_pub.publish(convert.vector3_cdr(t_ns, mu))
        self._tf_pub.publish(convert.tf_cdr(t_ns, self._frame, self._robot, pose, e.pose))


    def _measured(self, t_ns: int) -> tuple[int, np.ndarray, float, float]:
        """When the pose the localization source reports at ``t_ns`` was measured, and that pose
        and twist: the true ones, or those of ``t_ns - delay``, plus noise."""
        s = self._state
        measured_ns, pose, v, omega = t_ns, s.pose, s.v, s.omega
        if self._delay_ns > 0:
            self._history.append((t_ns, s.pose.copy(), s.v, s.omega))
            while len(self._history) > 1 and self._history[1][0] <= t_ns - self._delay_ns:
                self._history.popleft()
            measured_ns, pose, v, omega = self._history[0]  # the newest state at least delay old
        if self._noise[0] > 0.0 or self._noise[1] > 0.0:
            pose = pose + self._rng.normal(0.0, 1.0, 3) * (self._noise[0], self._noise[0],
                                                           self._noise[1])
        return measured_ns, pose, v, omega


def main(args: list[str] | None = None) -> None:
    spin(SimRobot, args, qos=DEFAULT_QOS)
