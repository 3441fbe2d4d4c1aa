"""Message <-> array conversions (the only module that knows message field layouts)."""
from __future__ import annotations

import struct
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from formation_core.angles import quaternion_from_yaw, yaw_from_quaternion
from formation_core.observer import LeaderEstimate

NS_PER_S = 1_000_000_000


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def raw_stamp_ns(data: bytes) -> int | None:
    """The leading stamp [ns] of a serialized (CDR, little endian) message whose first field is a
    builtin_interfaces/Time: every std_msgs/Header message, and rosgraph_msgs/Clock. None when
    ``data`` is too short. Lets the recorder's hot path read stamps without deserialising."""
    if len(data) < 12:
        return None
    sec, nanosec = struct.unpack_from("<iI", data, 4)  # 4-byte encapsulation header first
    return int(sec) * NS_PER_S + int(nanosec)


def to_stamp(t_ns: int) -> Time:
    return Time(sec=int(t_ns // NS_PER_S), nanosec=int(t_ns % NS_PER_S))


def odometry_state(msg: Odometry) -> tuple[int, np.ndarray, float, float]:
    """(stamp [ns], pose (x, y, theta), v [m/s], omega [rad/s]) of an odometry message."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    pose = np.array([p.x, p.y, yaw_from_quaternion(q.z, q.w, q.x, q.y)])
    return stamp_ns(msg.header.stamp), pose, float(msg.twist.twist.linear.x), float(
        msg.twist.twist.angular.z
    )


def odometry(t_ns: int, pose: Any, v: float, omega: float, frame_id: str, child: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp = to_stamp(t_ns)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child
    msg.pose.pose.position.x = float(pose[0])
    msg.pose.pose.position.y = float(pose[1])
    qx, qy, qz, qw = quaternion_from_yaw(float(pose[2]))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(omega)
    return msg


def twist_values(msg: Twist | TwistStamped) -> tuple[float, float]:
    """(v, omega) of a Twist or TwistStamped."""
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(twist.linear.x), float(twist.angular.z)


def twist(v: float, omega: float, stamped: bool, t_ns: int = 0, frame_id: str = "") -> Any:
    inner = Twist()
    inner.linear.x = float(v)
    inner.angular.z = float(omega)
    if not stamped:
        return inner
    msg = TwistStamped()
    msg.header.stamp = to_stamp(t_ns)
    msg.header.frame_id = frame_id
    msg.twist = inner
    return msg


def vector3(t_ns: int, values: Any, frame_id: str = "") -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = to_stamp(t_ns)
    msg.header.frame_id = frame_id
    padded = list(values) + [0.0] * (3 - len(values))
    msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in padded[:3])
    return msg


def all_finite(*values: Any) -> bool:
    """True when every number in ``values`` (scalars or arrays) is finite."""
    return all(bool(np.all(np.isfinite(np.asarray(v, dtype=float)))) for v in values)


ESTIMATE_FIELDS = ("x", "y", "theta", "v", "omega")


def leader_estimate_msg(estimate: LeaderEstimate, frame_id: str) -> JointState:
    """A :class:`formation_core.observer.LeaderEstimate` as sensor_msgs/JointState.

    ``name`` = x, y, theta, v, omega; ``position`` = their values; ``velocity`` = their time
    derivatives (x', y', theta' of the pose, v', omega'): named, stamped, standard.
    """
    msg = JointState()
    msg.header.stamp = to_stamp(int(round(estimate.stamp_s * NS_PER_S)))
    msg.header.frame_id = frame_id
    msg.name = list(ESTIMATE_FIELDS)
    msg.position = [*map(float, estimate.pose), float(estimate.v), float(estimate.omega)]
    msg.velocity = [*map(float, estimate.pose_rate), float(estimate.v_rate),
                    float(estimate.omega_rate)]
    return msg


def no_estimate_msg(t_ns: int, frame_id: str) -> JointState:
    """The per-tick "I have no estimate" marker: a stamped JointState with no joints."""
    msg = JointState()
    msg.header.stamp = to_stamp(t_ns)
    msg.header.frame_id = frame_id
    return msg


def is_no_estimate(msg: JointState) -> bool:
    return not msg.name and not msg.position and not msg.velocity


def leader_estimate(msg: JointState) -> LeaderEstimate | None:
    """sensor_msgs/JointState -> LeaderEstimate (None when the layout is not ours)."""
    if list(msg.name) != list(ESTIMATE_FIELDS) or len(msg.position) != 5 or len(msg.velocity) != 5:
        return None
    p, r = [float(c) for c in msg.position], [float(c) for c in msg.velocity]
    return LeaderEstimate(stamp_ns(msg.header.stamp) / NS_PER_S, (p[0], p[1], p[2]),
                          (r[0], r[1], r[2]), p[3], r[3], p[4], r[4])
