"""Pure-Python CDR codec for the few message types the stack publishes and hears on its hot path.

Building an rclpy message and serialising it (or deserialising one) costs tens of microseconds per
message; rclpy publishes raw bytes (``Publisher.publish(bytes)``) and hands raw bytes to a
subscription created with ``raw=True``. This module turns the values :mod:`swarm_ros.convert`
puts into (and takes out of) nav_msgs/Odometry, geometry_msgs/Twist(Stamped), Vector3Stamped,
swarm_interfaces/LeaderEstimate, tf2_msgs/TFMessage and rosgraph_msgs/Clock straight into (and
out of) those bytes, with :mod:`struct` and precompiled layouts, so a node can skip message
objects altogether. sensor_msgs/JointState, which carried leader estimates before
swarm_interfaces, is still decoded: the report reads older bags.

The contract is the typed path, exactly:

* an ``encode_*`` function returns what ``rclpy.serialization.serialize_message`` returns for the
  message :mod:`swarm_ros.convert` builds from the same values: the same length and the same
  bytes, except that alignment padding is zero here, where Fast DDS leaves whatever was in its
  buffer;
* a ``decode_*`` function gives what ``deserialize_message`` plus the :mod:`swarm_ros.convert`
  accessor gives, bit for bit (theta through the same normalisation and NaN rules as
  ``convert._yaw``). Decoded records carry ``sec`` and ``nanosec`` under those names, so
  ``convert.stamp_problem`` / ``convert.stamp_ns`` take them as they take a Time.

Layout (XCDR1 plain CDR, what rclpy and Fast DDS produce): a 4-byte encapsulation header (00 01 00
00 = little endian), then the fields in order, each aligned to its size (float64 to 8) relative to
the byte after the header; a string is a uint32 length that counts its NUL, its bytes and the NUL;
a sequence is a uint32 count then its elements (aligned only when there is at least one).

Only little-endian plain CDR is parsed here. Any other encapsulation (big endian, XCDR2, ...) is
handed to ``rclpy.serialization.deserialize_message`` (imported on first use), whose message gives
the same record. Malformed input (truncated, a length beyond the buffer, a string that is not
NUL-terminated UTF-8 without inner NULs) raises :class:`CdrError`; rclpy would accept some of those
strings (cut at an inner NUL, undecodable bytes replaced), so this codec is stricter, never
different.
"""
from __future__ import annotations

import importlib
import math
import struct
from functools import lru_cache
from typing import Any, NamedTuple

from formation_core.angles import quaternion_from_yaw, yaw_from_quaternion
from formation_core.observer import LeaderEstimate

NS_PER_S = 1_000_000_000
# the joint names of a leader estimate as sensor_msgs/JointState, in bags of older versions (the
# values in ``position``, their rates in ``velocity``; no joints: no estimate at this tick)
ESTIMATE_FIELDS = ("x", "y", "theta", "v", "omega")

_HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
_STAMP = struct.Struct("<4siI")  # encapsulation header + builtin_interfaces/Time
_STAMP_LEN = struct.Struct("<iII")  # Time + the length of the string that follows it (header.frame_id)
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_TWIST = struct.Struct("<4sd32xd")  # linear (v, 0, 0), angular (0, 0, omega)
_TWIST_BODY = struct.Struct("<d32xd")
_VECTOR3 = struct.Struct("<3d")
# swarm_interfaces/LeaderEstimate after its frame id: bool valid, then (8-aligned) x, y, theta,
# v, omega, x_rate, y_rate, theta_rate, v_rate, omega_rate
_ESTIMATE_VALUES = struct.Struct("<10d")
# geometry_msgs/Transform: translation (x, y, z), rotation (x, y, z, w)
_TRANSFORM = struct.Struct("<7d")
# From the 8-aligned start of an Odometry's pose: position (x, y, z), orientation (x, y, z, w),
# pose covariance [36], twist linear (x, y, z), angular (x, y, z), twist covariance [36].
_ODOMETRY_BODY = struct.Struct("<2d8x4d288xd32xd288x")
_ODOMETRY_TAIL = "2d24x2d288xd32xd288x"  # the same, written: z, qx, qy (all 0.0) as zero bytes


class CdrError(ValueError):
    """A buffer that is not a valid serialized message of the expected type."""


class OdometryData(NamedTuple):
    """What a node takes from a nav_msgs/Odometry: the raw stamp, frames, planar state, and the
    raw orientation quaternion (theta is ``convert._yaw`` of it: NaN when it has no direction)."""

    sec: int
    nanosec: int
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    theta: float
    v: float
    omega: float
    qx: float
    qy: float
    qz: float
    qw: float

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


class TwistStampedData(NamedTuple):
    """A geometry_msgs/TwistStamped's stamp, frame and (v, omega) = (linear.x, angular.z)."""

    sec: int
    nanosec: int
    frame_id: str
    v: float
    omega: float

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


class Vector3StampedData(NamedTuple):
    """A geometry_msgs/Vector3Stamped's stamp, frame and vector."""

    sec: int
    nanosec: int
    frame_id: str
    x: float
    y: float
    z: float

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


class LeaderEstimateData(NamedTuple):
    """A swarm_interfaces/LeaderEstimate's fields, in its order (``valid`` False: no estimate
    at this tick)."""

    sec: int
    nanosec: int
    frame_id: str
    valid: bool
    x: float
    y: float
    theta: float
    v: float
    omega: float
    x_rate: float
    y_rate: float
    theta_rate: float
    v_rate: float
    omega_rate: float

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


class Transform(NamedTuple):
    """One geometry_msgs/TransformStamped of a tf2_msgs/TFMessage: ``child`` in ``parent`` at
    (x, y, z), rotated by the quaternion (qx, qy, qz, qw)."""

    sec: int
    nanosec: int
    parent: str
    child: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


class JointStateData(NamedTuple):
    """A sensor_msgs/JointState's stamp, frame and its four sequences."""

    sec: int
    nanosec: int
    frame_id: str
    names: list[str]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


# ---------------------------------------------------------------------------------------------
# Encoding


def _stamp(t_ns: int) -> tuple[int, int]:
    """(sec, nanosec) as ``convert.to_stamp`` computes them (floor division and its remainder)."""
    sec, nanosec = divmod(t_ns, NS_PER_S)
    return int(sec), int(nanosec)


def _string(text: str, offset: int) -> tuple[bytes, int]:
    """A CDR string at absolute ``offset`` (its alignment padding first): (bytes, end offset).
    Cut at its first NUL, as rclpy cuts it (it hands the text to C as a NUL-terminated string)."""
    try:
        raw = text.encode().split(b"\x00", 1)[0]
    except UnicodeEncodeError as exc:
        raise CdrError(f"string {text!r} is not encodable as UTF-8: {exc.reason}") from None
    out = bytes(-offset & 3) + _U32.pack(len(raw) + 1) + raw + b"\x00"
    return out, offset + len(out)


def _align8(offset: int) -> int:
    """The absolute offset at or after ``offset`` that is 8-aligned relative to the header's end."""
    return offset + ((4 - offset) & 7)


@lru_cache(maxsize=256)
def _odometry_layout(frame_id: str, child_frame_id: str) -> tuple[struct.Struct, bytes]:
    """The Struct of an Odometry with these frames and its constant frame block (after the stamp,
    through the padding before the pose)."""
    head, end = _string(frame_id, 12)
    child, end = _string(child_frame_id, end)
    block = head + child + bytes(_align8(end) - end)
    return struct.Struct(f"<4siI{len(block)}s{_ODOMETRY_TAIL}"), block


def encode_odometry(t_ns: int, x: float, y: float, theta: float, v: float, omega: float,
                    frame_id: str, child_frame_id: str) -> bytes:
    """``serialize_message(convert.odometry(t_ns, (x, y, theta), v, omega, frame_id, child))``:
    orientation from ``quaternion_from_yaw(theta)``, z, covariances and the other twist
    components zero."""
    layout, block = _odometry_layout(frame_id, child_frame_id)
    sec, nanosec = _stamp(t_ns)
    _, _, qz, qw = quaternion_from_yaw(float(theta))
    try:
        return layout.pack(_HEADER, sec, nanosec, block, x, y, qz, qw, v, omega)
    except struct.error as exc:
        raise CdrError(f"odometry not encodable: {exc}") from None


@lru_cache(maxsize=256)
def _stamped_struct(frame_id: str, tail: str) -> tuple[struct.Struct, bytes]:
    """The Struct of a stamp, ``frame_id`` padded to 8-alignment and ``tail`` (a struct format),
    and the constant frame block."""
    head, end = _string(frame_id, 12)
    block = head + bytes(_align8(end) - end)
    return struct.Struct(f"<4siI{len(block)}s{tail}"), block


def encode_vector3_stamped(t_ns: int, x: float, y: float, z: float, frame_id: str = "") -> bytes:
    """``serialize_message(convert.vector3(t_ns, [x, y, z], frame_id))``."""
    layout, block = _stamped_struct(frame_id, "3d")
    sec, nanosec = _stamp(t_ns)
    try:
        return layout.pack(_HEADER, sec, nanosec, block, x, y, z)
    except struct.error as exc:
        raise CdrError(f"vector3 not encodable: {exc}") from None


def encode_twist(v: float, omega: float) -> bytes:
    """``serialize_message(convert.twist(v, omega, stamped=False))``."""
    try:
        return _TWIST.pack(_HEADER, v, omega)
    except struct.error as exc:
        raise CdrError(f"twist not encodable: {exc}") from None


def encode_twist_stamped(t_ns: int, v: float, omega: float, frame_id: str) -> bytes:
    """``serialize_message(convert.twist(v, omega, True, t_ns, frame_id))``."""
    layout, block = _stamped_struct(frame_id, "d32xd")
    sec, nanosec = _stamp(t_ns)
    try:
        return layout.pack(_HEADER, sec, nanosec, block, v, omega)
    except struct.error as exc:
        raise CdrError(f"twist not encodable: {exc}") from None


@lru_cache(maxsize=256)
def _estimate_layout(frame_id: str) -> tuple[struct.Struct, bytes]:
    """The Struct of a LeaderEstimate with this frame and its constant frame block."""
    head, end = _string(frame_id, 12)
    pad = _align8(end + 1) - (end + 1)  # after the bool, to the first float64
    return struct.Struct(f"<4siI{len(head)}s?{pad}x10d"), head


def encode_leader_estimate(estimate: LeaderEstimate, frame_id: str) -> bytes:
    """``serialize_message(convert.leader_estimate_msg(estimate, frame_id))``: valid, the
    values and their rates."""
    layout, block = _estimate_layout(frame_id)
    sec, nanosec = _stamp(int(round(estimate.stamp_s * NS_PER_S)))
    p, r = estimate.pose, estimate.pose_rate
    try:
        return layout.pack(_HEADER, sec, nanosec, block, True, p[0], p[1], p[2], estimate.v,
                           estimate.omega, r[0], r[1], r[2], estimate.v_rate, estimate.omega_rate)
    except struct.error as exc:
        raise CdrError(f"leader estimate not encodable: {exc}") from None


def encode_no_estimate(t_ns: int, frame_id: str) -> bytes:
    """``serialize_message(convert.no_estimate_msg(t_ns, frame_id))``: valid false, every
    number zero."""
    layout, block = _estimate_layout(frame_id)
    sec, nanosec = _stamp(t_ns)
    try:
        return layout.pack(_HEADER, sec, nanosec, block, False, *(0.0,) * 10)
    except struct.error as exc:
        raise CdrError(f"no-estimate not encodable: {exc}") from None


@lru_cache(maxsize=256)
def _transform_block(parent: str, child: str, offset: int) -> tuple[bytes, int]:
    """A TransformStamped's frames from its (4-aligned) ``offset``, after its stamp: the bytes
    from the frame id through the padding before the translation, and the end offset."""
    head, end = _string(parent, offset)
    tail, end = _string(child, end)
    block = head + tail + bytes(_align8(end) - end)
    return block, _align8(end)


def encode_tf(transforms: list[Transform]) -> bytes:
    """``serialize_message`` of a tf2_msgs/TFMessage of these transforms (what
    ``convert.tf_message`` builds from them)."""
    out = [_HEADER, _U32.pack(len(transforms))]
    end = 8
    try:
        for t in transforms:
            out.append(bytes(-end & 3))
            end += -end & 3
            out.append(_TIME.pack(t.sec, t.nanosec))
            block, end = _transform_block(t.parent, t.child, end + 8)
            out.append(block)
            out.append(_TRANSFORM.pack(t.x, t.y, t.z, t.qx, t.qy, t.qz, t.qw))
            end += 56
    except struct.error as exc:
        raise CdrError(f"transform not encodable: {exc}") from None
    return b"".join(out)


def planar_transform(t_ns: int, parent: str, child: str, x: float, y: float,
                     theta: float) -> Transform:
    """The transform of a pose (x, y, theta) in the plane, rotation from ``quaternion_from_yaw``
    (as odometry's orientation)."""
    sec, nanosec = _stamp(t_ns)
    qx, qy, qz, qw = quaternion_from_yaw(float(theta))
    return Transform(sec, nanosec, parent, child, float(x), float(y), 0.0, qx, qy, qz, qw)


def encode_clock(t_ns: int) -> bytes:
    """``serialize_message(rosgraph_msgs.msg.Clock(clock=convert.to_stamp(t_ns)))``."""
    sec, nanosec = _stamp(t_ns)
    try:
        return _STAMP.pack(_HEADER, sec, nanosec)
    except struct.error as exc:
        raise CdrError(f"clock not encodable: {exc}") from None


# ---------------------------------------------------------------------------------------------
# Decoding


# Strings already read (their raw bytes, NUL included -> text): frame ids and joint names repeat
# on every message of a topic, so their checks and UTF-8 decoding are done once per string.
_TEXTS: dict[bytes, str] = {}
_TEXTS_MAX = 4096


def _read_string(data: bytes, offset: int) -> tuple[str, int]:
    """The CDR string whose length field is at absolute ``offset`` (4-aligned): (text, end)."""
    (size,) = _U32.unpack_from(data, offset)
    offset += 4
    end = offset + size
    raw = data[offset:end]
    if len(raw) != size:
        raise CdrError(f"string of {size} bytes at offset {offset} runs past the buffer's end "
                       f"({len(data)} bytes)")
    text = _TEXTS.get(raw)
    if text is not None:
        return text, end
    if size == 0:  # not what a writer sends, but what Fast CDR reads as ""
        return "", end
    if raw[-1] != 0 or raw.find(0, 0, -1) >= 0:
        raise CdrError(f"string at offset {offset} is not NUL-terminated or holds a NUL")
    try:
        text = raw[:-1].decode()
    except UnicodeDecodeError as exc:
        raise CdrError(f"string at offset {offset} is not UTF-8: {exc.reason}") from None
    if len(_TEXTS) < _TEXTS_MAX:
        _TEXTS[raw] = text
    return text, end


def _head(data: bytes) -> tuple[int, int, str, int]:
    """A header-first message's (sec, nanosec, frame_id, offset after frame_id)."""
    sec, nanosec, _ = _STAMP_LEN.unpack_from(data, 4)
    frame_id, end = _read_string(data, 12)
    return sec, nanosec, frame_id, end


def _fallback(data: bytes, type_name: str) -> Any:
    """The message rclpy deserialises from ``data`` (an encapsulation this module does not
    parse), as ``type_name`` ("package/msg/Type")."""
    from rclpy.serialization import deserialize_message

    package, _, name = type_name.rpartition("/")
    try:
        return deserialize_message(data, getattr(importlib.import_module(package.replace("/", ".")),
                                                 name))
    except Exception as exc:  # rclpy's RMWError and friends: one type for the caller
        raise CdrError(f"{type_name} (encapsulation {bytes(data[:4]).hex()}): "
                       f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def _plain(data: bytes) -> bool:
    """Whether ``data`` is little-endian plain CDR (parsed here); raises when it has no header."""
    if len(data) < 4:
        raise CdrError(f"{len(data)} bytes: no encapsulation header")
    return data[0] == 0 and data[1] == 1


def _truncated(what: str, data: bytes) -> CdrError:
    """The error of a buffer that ends before the last field of a ``what`` does."""
    return CdrError(f"truncated {what} ({len(data)} bytes)")


def quaternion_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw of an orientation quaternion; NaN when it has no direction (zero-length, non-finite).
    A non-unit quaternion is normalised first (a unit one is used as it is, bit for bit). The
    typed path (``convert._yaw``) calls this too."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not (math.isfinite(n2) and n2 > 1e-12):
        return math.nan
    if abs(n2 - 1.0) > 1e-9:
        s = 1.0 / math.sqrt(n2)
        return yaw_from_quaternion(qz * s, qw * s, qx * s, qy * s)
    return yaw_from_quaternion(qz, qw, qx, qy)


def _odometry_data(sec: int, nanosec: int, frame_id: str, child: str, x: float, y: float,
                   qx: float, qy: float, qz: float, qw: float, v: float, omega: float
                   ) -> OdometryData:
    """The record of an odometry's fields, theta from its quaternion (both decoding paths)."""
    return OdometryData(sec, nanosec, frame_id, child, x, y, quaternion_yaw(qx, qy, qz, qw), v, omega,
                        qx, qy, qz, qw)


def decode_odometry(data: bytes) -> OdometryData:
    """A serialized nav_msgs/Odometry -> :class:`OdometryData` (``convert.odometry_state``'s
    values, bit for bit, and the raw stamp and quaternion)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "nav_msgs/msg/Odometry")
        p, q, t = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
        return _odometry_data(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                              m.child_frame_id, p.x, p.y, q.x, q.y, q.z, q.w, t.linear.x,
                              t.angular.z)
    try:
        sec, nanosec, frame_id, end = _head(data)
        child, end = _read_string(data, end + (-end & 3))
        x, y, qx, qy, qz, qw, v, omega = _ODOMETRY_BODY.unpack_from(data, _align8(end))
    except struct.error:
        raise _truncated("Odometry", data) from None
    return _odometry_data(sec, nanosec, frame_id, child, x, y, qx, qy, qz, qw, v, omega)


def decode_twist(data: bytes) -> tuple[float, float]:
    """A serialized geometry_msgs/Twist -> (v, omega) = (linear.x, angular.z)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "geometry_msgs/msg/Twist")
        return m.linear.x, m.angular.z
    try:
        return _TWIST_BODY.unpack_from(data, 4)
    except struct.error:
        raise _truncated("Twist", data) from None


def decode_twist_stamped(data: bytes) -> TwistStampedData:
    """A serialized geometry_msgs/TwistStamped -> stamp, frame, (v, omega)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "geometry_msgs/msg/TwistStamped")
        return TwistStampedData(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                m.twist.linear.x, m.twist.angular.z)
    try:
        sec, nanosec, frame_id, end = _head(data)
        v, omega = _TWIST_BODY.unpack_from(data, _align8(end))
    except struct.error:
        raise _truncated("TwistStamped", data) from None
    return TwistStampedData(sec, nanosec, frame_id, v, omega)


def decode_vector3_stamped(data: bytes) -> Vector3StampedData:
    """A serialized geometry_msgs/Vector3Stamped -> stamp, frame, x, y, z."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "geometry_msgs/msg/Vector3Stamped")
        return Vector3StampedData(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                  m.vector.x, m.vector.y, m.vector.z)
    try:
        sec, nanosec, frame_id, end = _head(data)
        x, y, z = _VECTOR3.unpack_from(data, _align8(end))
    except struct.error:
        raise _truncated("Vector3Stamped", data) from None
    return Vector3StampedData(sec, nanosec, frame_id, x, y, z)


def _read_doubles(data: bytes, offset: int) -> tuple[tuple[float, ...], int]:
    """The float64 sequence whose count is at absolute ``offset`` (4-aligned): (values, end)."""
    (count,) = _U32.unpack_from(data, offset)
    offset += 4
    if count == 0:
        return (), offset
    offset = _align8(offset)
    if count > (len(data) - offset) // 8:
        raise CdrError(f"sequence of {count} float64 at offset {offset} runs past the buffer's "
                       f"end ({len(data)} bytes)")
    return struct.unpack_from(f"<{count}d", data, offset), offset + 8 * count


def decode_estimate(data: bytes) -> LeaderEstimateData:
    """A serialized swarm_interfaces/LeaderEstimate -> :class:`LeaderEstimateData`."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "swarm_interfaces/msg/LeaderEstimate")
        return LeaderEstimateData(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                  m.valid, m.x, m.y, m.theta, m.v, m.omega, m.x_rate, m.y_rate,
                                  m.theta_rate, m.v_rate, m.omega_rate)
    try:
        sec, nanosec, frame_id, end = _head(data)
        valid = data[end]
        values = _ESTIMATE_VALUES.unpack_from(data, _align8(end + 1))
    except (struct.error, IndexError):
        raise _truncated("LeaderEstimate", data) from None
    if valid > 1:  # Fast CDR refuses a bool that is neither 0 nor 1
        raise CdrError(f"bool 'valid' at offset {end} is {valid}, not 0 or 1")
    return LeaderEstimateData(sec, nanosec, frame_id, valid == 1, *values)


def is_no_estimate(state: LeaderEstimateData) -> bool:
    """``convert.is_no_estimate``: the per-tick "no estimate" marker (valid false)."""
    return not state.valid


def leader_estimate(state: LeaderEstimateData) -> LeaderEstimate | None:
    """``convert.leader_estimate``: the LeaderEstimate of a decoded message, None when it says
    "no estimate at this tick"."""
    if not state.valid:
        return None
    return LeaderEstimate(state.stamp_ns / NS_PER_S, (state.x, state.y, state.theta),
                          (state.x_rate, state.y_rate, state.theta_rate), state.v, state.v_rate,
                          state.omega, state.omega_rate)


def decode_leader_estimate(data: bytes) -> LeaderEstimate | None:
    """``convert.leader_estimate(deserialize_message(data, LeaderEstimate))``."""
    return leader_estimate(decode_estimate(data))


def decode_tf(data: bytes) -> list[Transform]:
    """A serialized tf2_msgs/TFMessage -> its transforms."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "tf2_msgs/msg/TFMessage")
        return [Transform(t.header.stamp.sec, t.header.stamp.nanosec, t.header.frame_id,
                          t.child_frame_id, t.transform.translation.x, t.transform.translation.y,
                          t.transform.translation.z, t.transform.rotation.x,
                          t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w)
                for t in m.transforms]
    out = []
    try:
        (count,) = _U32.unpack_from(data, 4)
        end = 8
        if count > (len(data) - end) // 72:  # every transform takes at least 72 bytes
            raise CdrError(f"{count} transforms cannot fit in {len(data)} bytes")
        for _ in range(count):
            end += -end & 3
            sec, nanosec = _TIME.unpack_from(data, end)
            parent, end = _read_string(data, end + 8)
            child, end = _read_string(data, end + (-end & 3))
            end = _align8(end)
            out.append(Transform(sec, nanosec, parent, child, *_TRANSFORM.unpack_from(data, end)))
            end += 56
    except struct.error:
        raise _truncated("TFMessage", data) from None
    return out


def decode_joint_state(data: bytes) -> JointStateData:
    """A serialized sensor_msgs/JointState -> stamp, frame, names, position, velocity, effort."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "sensor_msgs/msg/JointState")
        return JointStateData(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                              list(m.name), tuple(m.position), tuple(m.velocity), tuple(m.effort))
    try:
        sec, nanosec, frame_id, end = _head(data)
        end += -end & 3
        (count,) = _U32.unpack_from(data, end)
        end += 4
        if count > (len(data) - end) // 4:  # every string takes at least its length field
            raise CdrError(f"{count} names at offset {end} cannot fit in {len(data)} bytes")
        names = []
        for _ in range(count):
            name, end = _read_string(data, end + (-end & 3))
            names.append(name)
        position, end = _read_doubles(data, end + (-end & 3))
        velocity, end = _read_doubles(data, end)
        effort, _ = _read_doubles(data, end)
    except struct.error:
        raise _truncated("JointState", data) from None
    return JointStateData(sec, nanosec, frame_id, names, position, velocity, effort)


def estimate_of_joint_state(state: JointStateData) -> LeaderEstimateData | None:
    """A leader estimate as an older version sent it (sensor_msgs/JointState: joints x, y, theta,
    v, omega, their rates in ``velocity``; no joints: no estimate) as the record of the message
    that replaced it; None when the JointState has another layout."""
    p, r = state.position, state.velocity
    if not state.names and not p and not r:
        return LeaderEstimateData(state.sec, state.nanosec, state.frame_id, False, *(0.0,) * 10)
    if tuple(state.names) != ESTIMATE_FIELDS or len(p) != 5 or len(r) != 5:
        return None
    return LeaderEstimateData(state.sec, state.nanosec, state.frame_id, True, *p, *r)


# Whole topics at once (swarm report): a topic's messages usually share one layout, the same
# frame ids and so the same length, which makes them a table numpy reads column by column.


def _uniform(datas: list[bytes], body: int) -> Any:
    """The messages as an (n, length) uint8 array when they have one length and the same bytes
    outside the stamp (bytes 4-11) up to ``body``: one layout, one set of strings. Else None."""
    import numpy as np

    length = len(datas[0])
    if any(len(d) != length for d in datas):
        return None
    table = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), length)
    if not ((table[:, :4] == table[0, :4]).all() and (table[:, 12:body] == table[0, 12:body]).all()):
        return None
    return table


def _column(table: Any, offset: int, dtype: str) -> Any:
    import numpy as np

    size = np.dtype(dtype).itemsize
    return np.ascontiguousarray(table[:, offset:offset + size]).view(dtype)[:, 0]


def _stamps_s(table: Any) -> Any:
    """sec + nanosec * 1e-9 of every row (what ``report`` computes for one message)."""
    return _column(table, 4, "<i4").astype(float) + _column(table, 8, "<u4").astype(float) * 1e-9


def _stamped_body(data: bytes) -> int:
    """Where a header-first message's body starts (8-aligned after its frame_id)."""
    _, _, _, end = _head(data)
    return _align8(end)


def _odometry_body(data: bytes) -> int:
    """Where an Odometry's pose starts (after frame_id and child_frame_id, 8-aligned)."""
    _, _, _, end = _head(data)
    _, end = _read_string(data, end + (-end & 3))
    return _align8(end)


def _table_columns(datas: list[bytes], body_of: Any, body: struct.Struct,
                   offsets: tuple[int, ...]) -> Any:
    """(n, 1 + len(offsets)) rows: each message's stamp [s], then the float64 fields at
    ``offsets`` from its body, for messages of one layout (:func:`_uniform`); else None."""
    import numpy as np

    if not datas:
        return None
    first = datas[0]
    try:
        if not _plain(first):
            return None
        start = body_of(first)
        body.unpack_from(first, start)  # the first message is whole
    except (struct.error, CdrError):
        return None
    table = _uniform(datas, start)
    if table is None:
        return None
    return np.column_stack([_stamps_s(table),
                            *(_column(table, start + k, "<f8") for k in offsets)])


def vector3_stamped_columns(datas: list[bytes]) -> Any:
    """Vector3Stamped messages of one layout -> (n, 4) rows (t, x, y, z), the same numbers as
    :func:`decode_vector3_stamped` message by message; None when they do not share a layout
    (then decode them one by one)."""
    return _table_columns(datas, _stamped_body, _VECTOR3, (0, 8, 16))


def odometry_columns(datas: list[bytes]) -> Any:
    """Odometry messages of one layout -> (n, 9) rows (t, x, y, qx, qy, qz, qw, v, omega), the
    numbers :func:`decode_odometry` reads message by message; None when they do not share a
    layout. Offsets: position x, y; orientation x, y, z, w; twist linear x, angular z
    (``_ODOMETRY_BODY``'s fields)."""
    return _table_columns(datas, _odometry_body, _ODOMETRY_BODY, (0, 8, 24, 32, 40, 48, 344, 384))


def _estimate_body(data: bytes) -> int:
    """Where a LeaderEstimate's ``valid`` lies (right after its frame id)."""
    _, _, _, end = _head(data)
    return end


def leader_estimate_columns(datas: list[bytes]) -> Any:
    """LeaderEstimate messages of one layout -> (n, 12) rows (t, valid, x, y, theta, v, omega,
    x_rate, y_rate, theta_rate, v_rate, omega_rate), the numbers :func:`decode_estimate` reads
    message by message (valid as 0.0 or 1.0); None when they do not share a layout or one has
    a bool that is neither 0 nor 1."""
    import numpy as np

    if not datas:
        return None
    first = datas[0]
    try:
        if not _plain(first):
            return None
        start = _estimate_body(first)
        _ESTIMATE_VALUES.unpack_from(first, _align8(start + 1))  # the first message is whole
    except (struct.error, CdrError):
        return None
    table = _uniform(datas, start)
    if table is None:
        return None
    valid = table[:, start]
    if (valid > 1).any():
        return None
    values = _align8(start + 1)
    return np.column_stack([_stamps_s(table), valid.astype(float),
                            *(_column(table, values + 8 * k, "<f8") for k in range(10))])


def raw_stamp_ns(data: bytes) -> int | None:
    """The leading stamp [ns] of a serialized (CDR, little endian) message whose first field is a
    builtin_interfaces/Time: every std_msgs/Header message, and rosgraph_msgs/Clock. None when
    ``data`` is too short. Lets the recorder's hot path read stamps without deserialising."""
    if len(data) < 12:
        return None
    sec, nanosec = _TIME.unpack_from(data, 4)  # 4-byte encapsulation header first
    return int(sec) * NS_PER_S + int(nanosec)


def decode_clock(data: bytes) -> tuple[int, int]:
    """A serialized rosgraph_msgs/Clock -> (sec, nanosec)."""
    if not isinstance(data, bytes):
        data = bytes(data)
    if not _plain(data):
        m = _fallback(data, "rosgraph_msgs/msg/Clock")
        return m.clock.sec, m.clock.nanosec
    try:
        sec, nanosec = _TIME.unpack_from(data, 4)
    except struct.error:
        raise _truncated("Clock", data) from None
    return sec, nanosec
