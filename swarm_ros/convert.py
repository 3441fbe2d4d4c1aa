"""Message <-> array conversions: rclpy message objects to and from the laws' values.

With :mod:`swarm_ros.cdr` (the same conversions straight to and from serialized bytes, without
rclpy) this is the message layer, the only place that knows message field layouts. The layer's
constants (``NS_PER_S``) are the codec's, imported from there: the codec imports nothing of this
module.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry

from formation_core.angles import quaternion_from_yaw
from formation_core.observer import LeaderEstimate
from swarm_ros import cdr
from swarm_ros.cdr import NS_PER_S
from swarm_ros.cdr import raw_stamp_ns as raw_stamp_ns  # re-exported: the recorder's hot path

try:  # built by colcon: a Jazzy workspace, or `make interfaces` from the PyPI wheels
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg
    from tf2_msgs.msg import TFMessage
except ImportError as exc:  # pragma: no cover - a venv made without `make`
    raise ImportError(f"{exc}: the message packages swarm_interfaces and tf2_msgs are not built; "
                      "run `make interfaces` (docs/interfaces.md)") from exc

T = TypeVar("T")


def period_ns(rate_hz: float) -> int:
    """The swarm's control period [ns] at ``rate_hz``: the one timing value every node derives
    its ticks from (the topology's ``rate_hz``, passed to each node under that name)."""
    return int(round(NS_PER_S / float(rate_hz)))

# Plausibility of what a node hears (bad input: said once, throttled, and ignored or answered by a
# stop). No pose [m], speed, rate or slip of a swarm comes near MAX_INPUT (the topology files'
# bound too); a message stamped more than MAX_STAMP_LEAD_NS ahead of the receiver's clock, or a
# /clock tick more than MAX_CLOCK_JUMP_NS ahead of the last one, is a glitch: taken, it would hold
# every later (true) message back as "older", and a plant or reference would integrate up to it
# (hours of 1 ms substeps for a far-future stamp).
MAX_INPUT = 1e6
MAX_STAMP_LEAD_NS = 10 * NS_PER_S
MAX_CLOCK_JUMP_NS = 1 * NS_PER_S


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def to_stamp(t_ns: int) -> Time:
    return Time(sec=int(t_ns // NS_PER_S), nanosec=int(t_ns % NS_PER_S))


def stamp_problem(stamp: Time, now_ns: int | None = None) -> str | None:
    """Why ``stamp`` cannot be a time of the swarm's clock (None: it can): negative, nanosec not
    below 1e9, or (given the receiver's ``now_ns``) more than MAX_STAMP_LEAD_NS ahead of it."""
    if stamp.sec < 0 or stamp.nanosec >= NS_PER_S:
        return f"invalid stamp (sec={stamp.sec}, nanosec={stamp.nanosec})"
    if now_ns is not None and stamp_ns(stamp) > max(now_ns, 0) + MAX_STAMP_LEAD_NS:
        return (f"stamp {stamp_ns(stamp) / NS_PER_S:.3f} s is more than "
                f"{MAX_STAMP_LEAD_NS / NS_PER_S:g} s ahead of the clock ({now_ns / NS_PER_S:.3f} s)")
    return None


def clock_problem(stamp: Time, last_ns: int) -> str | None:
    """Why a /clock tick is a glitch (None: it is not): an invalid stamp, or a jump of more than
    MAX_CLOCK_JUMP_NS ahead of ``last_ns`` (the last tick taken; negative before the first: a
    node that starts, or restarts, on a running clock takes its first tick whatever its time)."""
    problem = stamp_problem(stamp)
    if problem is None and last_ns >= 0 and stamp_ns(stamp) - last_ns > MAX_CLOCK_JUMP_NS:
        problem = (f"clock jumped from {max(last_ns, 0) / NS_PER_S:.3f} s to "
                   f"{stamp_ns(stamp) / NS_PER_S:.3f} s (more than "
                   f"{MAX_CLOCK_JUMP_NS / NS_PER_S:g} s in one tick)")
    return problem


def _yaw(q: Any) -> float:
    """Yaw of an orientation quaternion message (:func:`swarm_ros.cdr.quaternion_yaw`: the
    decoded and the typed path give the same bits)."""
    return cdr.quaternion_yaw(q.x, q.y, q.z, q.w)


def odometry_state(msg: Odometry) -> tuple[int, np.ndarray, float, float]:
    """(stamp [ns], pose (x, y, theta), v [m/s], omega [rad/s]) of an odometry message; theta is
    NaN when the orientation is no rotation (a zero-length or non-finite quaternion)."""
    p = msg.pose.pose.position
    pose = np.array([p.x, p.y, _yaw(msg.pose.pose.orientation)])
    return stamp_ns(msg.header.stamp), pose, float(msg.twist.twist.linear.x), float(
        msg.twist.twist.angular.z
    )


def odometry_values(m: cdr.OdometryData) -> tuple[int, np.ndarray, float, float]:
    """What :func:`odometry_state` gives, from an odometry decoded by :mod:`swarm_ros.cdr`."""
    return m.stamp_ns, np.array((m.x, m.y, m.theta)), m.v, m.omega


def decoded(decode: Callable[[bytes], T], data: bytes, warn: Callable[[str], Any],
            what: str) -> T | None:
    """``decode(data)``, or None after saying (through ``warn``) that ``what`` was malformed: the
    nodes take their hot-path topics as raw CDR (:mod:`swarm_ros.cdr`)."""
    try:
        return decode(data)
    except cdr.CdrError as exc:
        warn(f"ignoring a malformed {what}: {exc}")
        return None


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


def vector3_cdr(t_ns: int, values: Any, frame_id: str = "") -> bytes:
    """:func:`vector3` serialized (raw CDR, ready for ``Publisher.publish``), without the message
    object: 1 us instead of about 30."""
    c = [float(v) for v in values][:3]
    c += [0.0] * (3 - len(c))
    return cdr.encode_vector3_stamped(t_ns, c[0], c[1], c[2], frame_id)


def twist_cdr(v: float, omega: float, stamped: bool, t_ns: int = 0, frame_id: str = "") -> bytes:
    """:func:`twist` serialized (raw CDR)."""
    if stamped:
        return cdr.encode_twist_stamped(t_ns, float(v), float(omega), frame_id)
    return cdr.encode_twist(float(v), float(omega))


def odometry_cdr(t_ns: int, pose: Any, v: float, omega: float, frame_id: str,
                 child: str) -> bytes:
    """:func:`odometry` serialized (raw CDR)."""
    return cdr.encode_odometry(t_ns, float(pose[0]), float(pose[1]), float(pose[2]), float(v),
                               float(omega), frame_id, child)


_SMALL = 16  # arrays up to this size are checked as Python floats: numpy's per-call cost dominates


def _numbers(values: tuple[Any, ...]) -> list[float] | None:
    """``values`` (scalars, small float arrays, tuples of them) as one flat list of numbers, or
    None when something is bigger or of another kind (then numpy checks it)."""
    out: list[float] = []
    for v in values:
        if type(v) is float or type(v) is int:
            out.append(v)
        elif type(v) is np.ndarray and v.size <= _SMALL and v.dtype.kind in "fi":
            out.extend(v.ravel().tolist())
        elif type(v) is tuple and all(type(c) is float or type(c) is int for c in v):
            out.extend(v)
        else:
            return None
    return out


def all_finite(*values: Any) -> bool:
    """True when every number in ``values`` (scalars or arrays) is finite."""
    numbers = _numbers(values)
    if numbers is not None:  # the per-message case, without numpy's per-call overhead
        return all(map(math.isfinite, numbers))
    return all(bool(np.all(np.isfinite(np.asarray(v, dtype=float)))) for v in values)


def all_plausible(*values: Any) -> bool:
    """True when every number in ``values`` is finite and within +-MAX_INPUT (what a node takes
    from a message; 1e300 is as bad as NaN: the laws would turn it into inf or saturate on it)."""
    numbers = _numbers(values)
    if numbers is not None:  # loops in C: NaN and inf fail isfinite, then the largest magnitude
        return all(map(math.isfinite, numbers)) and (not numbers or max(map(abs, numbers)) <= MAX_INPUT)
    return all(bool(np.all(np.abs(np.asarray(v, dtype=float)) <= MAX_INPUT)) for v in values)


def input_problem(stamp: Time, now_ns: int | None, *values: Any) -> str | None:
    """Why a message with ``stamp`` and ``values`` is bad input (None: it is good)."""
    if not all_plausible(*values):
        return f"non-finite or absurd values (beyond +-{MAX_INPUT:g})"
    return stamp_problem(stamp, now_ns)


def leader_estimate_msg(estimate: LeaderEstimate, frame_id: str) -> LeaderEstimateMsg:
    """A :class:`formation_core.observer.LeaderEstimate` as swarm_interfaces/LeaderEstimate:
    valid, the pose, v and omega, and their time derivatives (x', y', theta' of the pose, v',
    omega'), stamped."""
    msg = LeaderEstimateMsg(valid=True)
    msg.header.stamp = to_stamp(int(round(estimate.stamp_s * NS_PER_S)))
    msg.header.frame_id = frame_id
    msg.x, msg.y, msg.theta = (float(c) for c in estimate.pose)
    msg.v, msg.omega = float(estimate.v), float(estimate.omega)
    msg.x_rate, msg.y_rate, msg.theta_rate = (float(c) for c in estimate.pose_rate)
    msg.v_rate, msg.omega_rate = float(estimate.v_rate), float(estimate.omega_rate)
    return msg


def no_estimate_msg(t_ns: int, frame_id: str) -> LeaderEstimateMsg:
    """The per-tick "I have no estimate" marker: a stamped LeaderEstimate, valid false."""
    msg = LeaderEstimateMsg(valid=False)
    msg.header.stamp = to_stamp(t_ns)
    msg.header.frame_id = frame_id
    return msg


def is_no_estimate(msg: LeaderEstimateMsg) -> bool:
    return not msg.valid


def leader_estimate(msg: LeaderEstimateMsg) -> LeaderEstimate | None:
    """swarm_interfaces/LeaderEstimate -> LeaderEstimate (None: no estimate at this tick)."""
    if not msg.valid:
        return None
    return LeaderEstimate(stamp_ns(msg.header.stamp) / NS_PER_S, (msg.x, msg.y, msg.theta),
                          (msg.x_rate, msg.y_rate, msg.theta_rate), msg.v, msg.v_rate, msg.omega,
                          msg.omega_rate)


def tf_message(transforms: list[cdr.Transform]) -> TFMessage:
    """tf2_msgs/TFMessage of these transforms (:func:`swarm_ros.cdr.encode_tf` gives its bytes)."""
    msg = TFMessage()
    for t in transforms:
        m = TransformStamped()
        m.header.stamp = Time(sec=t.sec, nanosec=t.nanosec)
        m.header.frame_id, m.child_frame_id = t.parent, t.child
        tr, q = m.transform.translation, m.transform.rotation
        tr.x, tr.y, tr.z = t.x, t.y, t.z
        q.x, q.y, q.z, q.w = t.qx, t.qy, t.qz, t.qw
        msg.transforms.append(m)
    return msg


def tf_cdr(t_ns: int, world_frame: str, robot: str, pose: Any, wheel_pose: Any) -> bytes:
    """The two transforms a robot's TF tree gets each tick, serialized (raw CDR), as REP 105
    and diff_drive_controller lay them out: ``<robot>/odom -> <robot>/base_link`` from the
    wheel odometry (``wheel_pose`` in the odom frame), and ``world -> <robot>/odom`` such that
    ``world -> <robot>/base_link`` through them is the pose source's ``pose`` (a frame has one
    parent in tf2, so the pose source moves the odom frame, as a localization node does)."""
    odom, base = f"{robot}/odom", f"{robot}/base_link"
    return cdr.encode_tf([cdr.planar_transform(t_ns, world_frame, odom,
                                               *odom_in_world(pose, wheel_pose)),
                          cdr.planar_transform(t_ns, odom, base, *wheel_pose)])


def odom_in_world(pose: Any, wheel_pose: Any) -> tuple[float, float, float]:
    """The pose of a robot's odom frame in the world, given its base's pose in the world
    (``pose``) and in the odom frame (``wheel_pose``): pose composed with wheel_pose's inverse."""
    x, y, th = (float(c) for c in pose)
    xo, yo, tho = (float(c) for c in wheel_pose)
    phi = th - tho
    c, s = math.cos(phi), math.sin(phi)
    return x - (c * xo - s * yo), y - (s * xo + c * yo), phi
