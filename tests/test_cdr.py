"""swarm_ros.cdr against rclpy's typed path: byte-identical encoders (but for padding, which Fast
DDS leaves uninitialised), decoders that give the same bits, and malformed input that raises
CdrError and nothing else.

The padding oracle is an independent, generic CDR writer driven by the message classes' own field
types (``get_fields_and_field_types``): it knows which bytes are alignment padding, what length
``serialize_message`` returns (Fast DDS's size estimate), and writes the big-endian buffers that
exercise the decoders' fallback to rclpy.
"""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped, Vector3, Vector3Stamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg
from tf2_msgs.msg import TFMessage

from bringup_scripts.bags.files import typestore
from formation_core.observer import LeaderEstimate
from swarm_ros import cdr, convert

# quaternion_from_yaw(inf) is NaN with numpy's warning, in convert as here
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
FAST = settings(max_examples=150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

_PRIMITIVES = {"double": "d", "int32": "i", "uint32": "I", "boolean": "?"}

TYPESTORE = typestore()  # Jazzy's and swarm_interfaces'


def reference_cdr(msg: Any, big_endian: bool = False) -> tuple[bytes, set[int], int]:
    """(serialized ``msg`` with zero padding, the padding byte offsets, the length
    ``serialize_message`` returns): XCDR1 plain CDR written from the message's field types."""
    order = ">" if big_endian else "<"
    out = bytearray(b"\x00\x00\x00\x00" if big_endian else b"\x00\x01\x00\x00")
    padding: set[int] = set()
    estimate = [0]  # the size estimate's offset (relative to the header's end)

    def align(n: int) -> None:
        while (len(out) - 4) % n:
            padding.add(len(out))
            out.append(0)
        estimate[0] += -estimate[0] % n

    def put(fmt: str, *values: Any) -> None:
        align(struct.calcsize(fmt[-1]))
        out.extend(struct.pack(order + fmt, *values))
        estimate[0] += struct.calcsize(fmt)

    def string(text: str) -> None:
        raw = text.encode() + b"\x00"
        put("I", len(raw))
        out.extend(raw)
        estimate[0] += len(raw)

    def walk(m: Any) -> None:
        for name, kind in m.get_fields_and_field_types().items():
            value = getattr(m, name)
            if kind == "string":
                string(value)
            elif kind in _PRIMITIVES:
                put(_PRIMITIVES[kind], value)
            elif kind == "double[36]":
                put("36d", *value)
            elif kind == "sequence<string>":
                put("I", len(value))
                for text in value:
                    string(text)
            elif kind == "sequence<double>":
                put("I", len(value))
                if len(value):
                    put(f"{len(value)}d", *value)
                else:  # the estimate aligns for the elements even when there are none
                    estimate[0] += -estimate[0] % 8
            elif kind.startswith("sequence<"):  # of messages (TFMessage's transforms)
                put("I", len(value))
                for element in value:
                    walk(element)
            else:
                assert "/" in kind, kind
                walk(value)

    walk(msg)
    return bytes(out), padding, 4 + estimate[0]


def assert_same_bytes(ours: bytes, msg: Any) -> None:
    """``ours`` is what a typed publisher of ``msg`` sends: ``serialize_message(msg)`` but for
    padding (zero in ``ours``) and for the bytes it adds after the last field (its buffer is
    sized by Fast DDS's estimate, which aligns for the elements of a trailing empty float64
    sequence; the wire, and rosbags' exact-size reader, have the data alone)."""
    theirs = serialize_message(msg)
    ref, padding, length = reference_cdr(msg)
    assert len(theirs) == length  # the oracle's idea of Fast DDS's length is right
    assert ours == ref
    for i, (a, b) in enumerate(zip(ours, theirs, strict=False)):
        assert a == b or i in padding, (i, ours.hex(), theirs.hex())
    name = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
    TYPESTORE.deserialize_cdr(ours, name)  # exactly sized, or it raises


def same(a: Any, b: Any) -> bool:
    """Equal, floats bit for bit (NaN equals NaN, -0.0 does not equal 0.0), through containers."""
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, LeaderEstimate) and isinstance(b, LeaderEstimate):
        return same(tuple(vars(a).values()), tuple(vars(b).values()))
    return type(a) is type(b) and a == b


floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 1.0, -1.0])
# Any time an int32 second holds (convert.to_stamp's range), plus the edges.
t_ns = st.integers(-(2**31) * cdr.NS_PER_S, (2**31 - 1) * cdr.NS_PER_S + cdr.NS_PER_S - 1) | \
    st.sampled_from([0, 1, cdr.NS_PER_S - 1, cdr.NS_PER_S, -1, (2**31 - 1) * cdr.NS_PER_S])
# No NUL: rclpy cuts a string there (test_frame_ids_are_cut_at_a_nul_as_rclpy_cuts_them)
text = st.characters(codec="utf-8", exclude_characters="\x00")
frames = st.text(text, max_size=9) | st.sampled_from(
    ["", "a", "ab", "abc", "abcd", "odom", "wörld", "robot_12/base", "ロボット"])
quaternion_parts = floats | st.floats(-2.0, 2.0)


def stamp(sec: int, nanosec: int) -> Time:
    return Time(sec=sec, nanosec=nanosec)


stamps = st.builds(stamp, st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1))


# ---------------------------------------------------------------------------------------------
# Encoders: the bytes serialize_message gives for what convert builds.


@FAST
@given(t_ns, floats, floats, floats, floats, floats, frames, frames)
def test_encode_odometry(t: int, x: float, y: float, theta: float, v: float, w: float,
                         frame: str, child: str) -> None:
    assert_same_bytes(cdr.encode_odometry(t, x, y, theta, v, w, frame, child),
                      convert.odometry(t, (x, y, theta), v, w, frame, child))


@FAST
@given(t_ns, floats, floats, floats, frames)
def test_encode_vector3_stamped(t: int, x: float, y: float, z: float, frame: str) -> None:
    assert_same_bytes(cdr.encode_vector3_stamped(t, x, y, z, frame),
                      convert.vector3(t, [x, y, z], frame))


@FAST
@given(t_ns, floats, floats, frames)
def test_encode_twists(t: int, v: float, w: float, frame: str) -> None:
    assert_same_bytes(cdr.encode_twist(v, w), convert.twist(v, w, False))
    assert_same_bytes(cdr.encode_twist_stamped(t, v, w, frame), convert.twist(v, w, True, t, frame))


@FAST
@given(st.floats(-2e9, 2e9) | st.sampled_from([0.0, 1e-9, 12.5]), st.lists(floats, min_size=10,
       max_size=10), frames)
def test_encode_leader_estimate(stamp_s: float, values: list[float], frame: str) -> None:
    est = LeaderEstimate(stamp_s, (values[0], values[1], values[2]), (values[3], values[4],
                         values[5]), values[6], values[7], values[8], values[9])
    assert_same_bytes(cdr.encode_leader_estimate(est, frame),
                      convert.leader_estimate_msg(est, frame))


@FAST
@given(t_ns, frames)
def test_encode_no_estimate_and_clock(t: int, frame: str) -> None:
    assert_same_bytes(cdr.encode_no_estimate(t, frame), convert.no_estimate_msg(t, frame))
    assert_same_bytes(cdr.encode_clock(t), Clock(clock=convert.to_stamp(t)))


def test_encoders_refuse_what_rclpy_would_garble() -> None:
    # rclpy (Jazzy: no field checks) wraps a second beyond int32 silently; the codec refuses it
    wrapped = serialize_message(convert.to_stamp(2**31 * cdr.NS_PER_S))
    assert struct.unpack_from("<i", wrapped, 4)[0] == -(2**31)
    for t in (2**31 * cdr.NS_PER_S, -(2**31 + 1) * cdr.NS_PER_S):
        with pytest.raises(cdr.CdrError):
            cdr.encode_clock(t)
    with pytest.raises(cdr.CdrError):
        cdr.encode_twist("fast", 0.0)  # type: ignore[arg-type]
    with pytest.raises(cdr.CdrError):
        cdr.encode_vector3_stamped(0, 1.0, 2.0, 3.0, "\ud800")


def test_frame_ids_are_cut_at_a_nul_as_rclpy_cuts_them() -> None:
    cut = deserialize_message(serialize_message(convert.no_estimate_msg(3, "ab\x00cd")),
                              LeaderEstimateMsg)
    assert cut.header.frame_id == "ab"
    assert cdr.encode_no_estimate(3, "ab\x00cd") == cdr.encode_no_estimate(3, "ab")
    assert cdr.decode_odometry(cdr.encode_odometry(0, 0, 0, 0, 0, 0, "a\x00b", "c")).frame_id == "a"


# ---------------------------------------------------------------------------------------------
# Decoders: what deserialize_message and convert give, on messages built with the classes.


def vector3s(kind: type) -> st.SearchStrategy[Any]:
    return st.builds(lambda x, y, z: kind(x=x, y=y, z=z), floats, floats, floats)


@st.composite
def odometries(draw: st.DrawFn) -> Odometry:
    m = Odometry()
    m.header.stamp = draw(stamps)
    m.header.frame_id, m.child_frame_id = draw(frames), draw(frames)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = draw(floats), draw(floats), draw(floats)
    kind = draw(st.sampled_from(["unit", "any", "zero"]))
    if kind == "unit":
        q.x, q.y, q.z, q.w = convert.quaternion_from_yaw(draw(st.floats(-10, 10)))
    elif kind == "any":
        q.x, q.y, q.z, q.w = (draw(quaternion_parts) for _ in range(4))
    else:
        q.x = q.y = q.z = q.w = draw(st.sampled_from([0.0, -0.0, 1e-7]))
    m.pose.covariance = np.array(draw(st.lists(floats, min_size=36, max_size=36)))
    t = m.twist.twist
    t.linear.x, t.linear.y, t.angular.z = draw(floats), draw(floats), draw(floats)
    return m


def decoded_odometry(m: Odometry) -> tuple[Any, ...]:
    """The typed path's values of an odometry message, in OdometryData's order."""
    stamp_ns, pose, v, w = convert.odometry_state(m)
    q = m.pose.pose.orientation
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, m.child_frame_id,
            float(pose[0]), float(pose[1]), float(pose[2]), v, w, q.x, q.y, q.z, q.w), stamp_ns


def big_endian(msg: Any) -> bytes:
    """``msg`` as big-endian CDR (encapsulation 00 00), which the decoders hand to rclpy."""
    return reference_cdr(msg, big_endian=True)[0]


@FAST
@given(odometries())
def test_decode_odometry(m: Odometry) -> None:
    values, stamp_ns = decoded_odometry(deserialize_message(serialize_message(m), Odometry))
    for data in (serialize_message(m), big_endian(m)):
        got = cdr.decode_odometry(data)
        assert same(tuple(got), values)
        assert got.stamp_ns == stamp_ns
        assert convert.stamp_problem(got) == convert.stamp_problem(m.header.stamp)  # duck-typed Time


@FAST
@given(st.builds(Twist, linear=vector3s(Vector3), angular=vector3s(Vector3)), stamps, frames)
def test_decode_twists(twist: Twist, time: Time, frame: str) -> None:
    stamped = TwistStamped(twist=twist)
    stamped.header.stamp, stamped.header.frame_id = time, frame
    for data in (serialize_message(twist), big_endian(twist)):
        assert same(cdr.decode_twist(data), convert.twist_values(twist))
    for data in (serialize_message(stamped), big_endian(stamped)):
        assert same(tuple(cdr.decode_twist_stamped(data)),
                    (time.sec, time.nanosec, frame, *convert.twist_values(stamped)))


@FAST
@given(stamps, frames, floats, floats, floats)
def test_decode_vector3_and_clock(time: Time, frame: str, x: float, y: float, z: float) -> None:
    m = Vector3Stamped()
    m.header.stamp, m.header.frame_id = time, frame
    m.vector.x, m.vector.y, m.vector.z = x, y, z
    for data in (serialize_message(m), big_endian(m)):
        assert same(tuple(cdr.decode_vector3_stamped(data)), (time.sec, time.nanosec, frame, x, y, z))
    clock = Clock(clock=time)
    for data in (serialize_message(clock), big_endian(clock)):
        assert cdr.decode_clock(data) == (time.sec, time.nanosec)


names = st.lists(st.sampled_from(cdr.ESTIMATE_FIELDS) | st.text(text, max_size=6), max_size=7)


@st.composite
def joint_states(draw: st.DrawFn) -> JointState:
    m = JointState()
    m.header.stamp, m.header.frame_id = draw(stamps), draw(frames)
    ours = draw(st.booleans())
    m.name = list(cdr.ESTIMATE_FIELDS) if ours else draw(names)
    sizes = st.sampled_from([5]) if ours and draw(st.booleans()) else st.integers(0, 7)
    m.position = [draw(floats) for _ in range(draw(sizes))]
    m.velocity = [draw(floats) for _ in range(draw(sizes))]
    m.effort = [draw(floats) for _ in range(draw(st.integers(0, 3)))]
    return m


@FAST
@given(joint_states())
def test_decode_joint_state(m: JointState) -> None:
    typed = deserialize_message(serialize_message(m), JointState)
    for data in (serialize_message(m), big_endian(m)):
        got = cdr.decode_joint_state(data)
        assert same(tuple(got), (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                 list(m.name), tuple(typed.position), tuple(typed.velocity),
                                 tuple(typed.effort)))
        # a leader estimate as older versions sent it (swarm report reads their bags)
        old = cdr.estimate_of_joint_state(got)
        if not m.name and not m.position and not m.velocity:
            assert old is not None and not old.valid and old.stamp_ns == got.stamp_ns
        elif tuple(m.name) == cdr.ESTIMATE_FIELDS and len(m.position) == len(m.velocity) == 5:
            assert old is not None and old.valid
            assert same(tuple(old), (*tuple(got)[:3], True, *typed.position, *typed.velocity))
        else:
            assert old is None


@st.composite
def leader_estimates(draw: st.DrawFn) -> LeaderEstimateMsg:
    m = LeaderEstimateMsg(valid=draw(st.booleans()))
    m.header.stamp, m.header.frame_id = draw(stamps), draw(frames)
    for name in cdr.LeaderEstimateData._fields[4:]:
        setattr(m, name, draw(floats))
    return m


@FAST
@given(leader_estimates())
def test_decode_leader_estimate(m: LeaderEstimateMsg) -> None:
    fields = tuple(cdr.LeaderEstimateData._fields[3:])
    for data in (serialize_message(m), big_endian(m)):
        got = cdr.decode_estimate(data)
        assert same(tuple(got), (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                 *(getattr(m, f) for f in fields)))
        assert cdr.is_no_estimate(got) == convert.is_no_estimate(m)
        assert same(cdr.decode_leader_estimate(data), convert.leader_estimate(m))


transforms = st.builds(cdr.Transform, st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1),
                       frames, frames, floats, floats, floats, floats, floats, floats, floats)


@FAST
@given(st.lists(transforms, max_size=4))
def test_encode_and_decode_tf(ts: list[cdr.Transform]) -> None:
    msg = convert.tf_message(ts)
    assert_same_bytes(cdr.encode_tf(ts), msg)
    for data in (serialize_message(msg), big_endian(msg)):
        assert same(cdr.decode_tf(data), ts)


def test_round_trips_of_our_messages() -> None:
    est = LeaderEstimate(12.5, (1.0, 2.0, 0.3), (0.1, 0.2, 0.01), 0.5, -0.0, math.nan, 1e300)
    assert same(cdr.decode_leader_estimate(cdr.encode_leader_estimate(est, "w")), est)
    marker = cdr.decode_estimate(cdr.encode_no_estimate(7, "w"))
    assert cdr.is_no_estimate(marker) and cdr.decode_leader_estimate(cdr.encode_no_estimate(7, "w")) \
        is None
    odom = cdr.decode_odometry(cdr.encode_odometry(5, 1.0, 2.0, 0.5, 0.25, -0.5, "o", "b"))
    assert (odom.stamp_ns, odom.x, odom.y, odom.v, odom.omega) == (5, 1.0, 2.0, 0.25, -0.5)
    assert odom.theta == convert.odometry_state(convert.odometry(5, (1, 2, 0.5), 0, 0, "o", "b"))[1][2]


# ---------------------------------------------------------------------------------------------
# Malformed input: CdrError and nothing else, never a value the typed path would not give.


_TYPES = {cdr.decode_odometry: Odometry, cdr.decode_twist: Twist,
          cdr.decode_twist_stamped: TwistStamped, cdr.decode_vector3_stamped: Vector3Stamped,
          cdr.decode_joint_state: JointState, cdr.decode_leader_estimate: LeaderEstimateMsg,
          cdr.decode_estimate: LeaderEstimateMsg, cdr.decode_tf: TFMessage, cdr.decode_clock: Clock}


def samples() -> list[tuple[Any, Any]]:
    """(decoder, a message it takes), with frames that leave padding before the floats."""
    est = LeaderEstimate(1.0, (1, 2, 3), (4, 5, 6), 7, 8, 9, 10)
    js = JointState(name=list(cdr.ESTIMATE_FIELDS), position=[1.0, 2, 3, 7, 9],
                    velocity=[4.0, 5, 6, 8, 10], effort=[1.0])
    js.header.frame_id = "ab"
    tf = convert.tf_message([cdr.planar_transform(5, "world", "f1/odom", 1, 2, 3),
                             cdr.planar_transform(5, "f1/odom", "f1/base_link", 4, 5, 6)])
    return [
        (cdr.decode_odometry, convert.odometry(5, (1, 2, 3), 4, 5, "a", "bcd")),
        (cdr.decode_twist, convert.twist(1, 2, False)),
        (cdr.decode_twist_stamped, convert.twist(1, 2, True, 5, "abc")),
        (cdr.decode_vector3_stamped, convert.vector3(5, [1, 2, 3], "ab")),
        (cdr.decode_joint_state, js),
        (cdr.decode_joint_state, JointState()),
        (cdr.decode_leader_estimate, convert.leader_estimate_msg(est, "x")),
        (cdr.decode_estimate, convert.leader_estimate_msg(est, "abc")),
        (cdr.decode_estimate, convert.no_estimate_msg(5, "abcd")),
        (cdr.decode_tf, tf),
        (cdr.decode_clock, Clock(clock=Time(sec=3, nanosec=4))),
    ]


def as_typed(decode: Any, data: bytes) -> Any:
    """What ``decode`` gives for the message rclpy reads from ``data`` (re-serialised by rclpy)."""
    return decode(serialize_message(deserialize_message(data, _TYPES[decode])))


def test_every_truncation_raises_or_decodes_the_same() -> None:
    for decode, msg in samples():
        data = serialize_message(msg)
        end = len(reference_cdr(msg)[0])  # the last field's end: only padding follows
        full = decode(data)
        for k in range(len(data)):
            try:
                got = decode(data[:k])
            except cdr.CdrError as exc:
                assert "\n" not in str(exc)
                continue
            assert k >= end, (decode.__name__, k, end)
            assert same(got, full)
            assert same(as_typed(decode, data[:k]), full)  # rclpy takes it too


def test_bad_strings_and_lengths() -> None:
    def vector3(raw: bytes, length: int | None = None) -> bytes:
        body = struct.pack("<iII", 1, 2, len(raw) if length is None else length) + raw
        return b"\x00\x01\x00\x00" + body + bytes(-len(body) % 8) + struct.pack("<3d", 1, 2, 3)

    assert cdr.decode_vector3_stamped(vector3(b"ok\x00")).frame_id == "ok"
    assert cdr.decode_vector3_stamped(vector3(b"")).frame_id == ""  # as Fast CDR reads it
    for raw in (b"ab", b"a\x00b\x00", b"\xff\xfe\x00", b"\xc3\x00"):  # rclpy: "ab", "a", U+FFFD..
        with pytest.raises(cdr.CdrError):
            cdr.decode_vector3_stamped(vector3(raw))
    for length in (2**32 - 1, 2**31, 1000):
        with pytest.raises(cdr.CdrError, match="past the buffer"):
            cdr.decode_vector3_stamped(vector3(b"a\x00", length))
    head = b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 2, 1) + b"\x00\x00\x00\x00"
    for count in (2**32 - 1, 2**29):
        with pytest.raises(cdr.CdrError):
            cdr.decode_joint_state(head + struct.pack("<I", count) + bytes(64))  # names
        with pytest.raises(cdr.CdrError):
            cdr.decode_joint_state(head + struct.pack("<II", 0, count) + bytes(64))  # position
    for short in (b"", b"\x00", b"\x00\x01\x00"):
        with pytest.raises(cdr.CdrError, match="no encapsulation header"):
            cdr.decode_clock(short)


def test_other_encapsulations_go_through_rclpy(monkeypatch: pytest.MonkeyPatch) -> None:
    data = big_endian(convert.twist(1.5, -2.5, False))
    assert data[:2] == b"\x00\x00" and data[4:] != serialize_message(convert.twist(1.5, -2.5, False))[4:]
    assert cdr.decode_twist(data) == (1.5, -2.5)
    with pytest.raises(cdr.CdrError, match="encapsulation 12340000"):
        cdr.decode_twist(b"\x12\x34\x00\x00" + bytes(48))
    taken: list[str] = []
    real = cdr._fallback

    def fallback(data: bytes, type_name: str) -> Any:
        taken.append(type_name)
        return real(data, type_name)

    monkeypatch.setattr(cdr, "_fallback", fallback)
    assert cdr.decode_clock(b"\x00\x00\x00\x00" + struct.pack(">iI", 3, 4)) == (3, 4)
    assert cdr.decode_clock(cdr.encode_clock(7)) == (0, 7)  # parsed here
    # XCDR2 plain little endian: rclpy's reading of it, whatever that is, is the answer
    xcdr2 = b"\x00\x07\x00\x00" + struct.pack("<6d", 1.5, 0, 0, 0, 0, -2.5)
    assert cdr.decode_twist(xcdr2) == convert.twist_values(deserialize_message(xcdr2, Twist))
    assert taken == ["rosgraph_msgs/msg/Clock", "geometry_msgs/msg/Twist"]


@settings(max_examples=300, deadline=None, database=None)
@given(st.binary(max_size=120), st.sampled_from(sorted(_TYPES, key=lambda f: f.__name__)),
       st.booleans())
def test_random_bytes_raise_only_cdr_error(data: bytes, decode: Any, plain: bool) -> None:
    if plain:
        data = b"\x00\x01\x00\x00" + data
    try:
        got = decode(data)
    except cdr.CdrError:
        return
    assert same(got, as_typed(decode, data))


@settings(max_examples=200, deadline=None, database=None)
@given(st.data())
def test_mutated_buffers_decode_as_rclpy_or_raise(data: st.DataObject) -> None:
    decode, msg = data.draw(st.sampled_from(samples()))
    buf = bytearray(serialize_message(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        buf[data.draw(st.integers(4, len(buf) - 1))] = data.draw(st.integers(0, 255))
    try:
        got = decode(bytes(buf))
    except cdr.CdrError:
        return
    assert same(got, as_typed(decode, bytes(buf)))


@pytest.mark.parametrize("frame", ["", "w", "ab", "abc", "world", "a_long_world_frame"])
@pytest.mark.parametrize("cells", [0, 1, 2, 5])
def test_a_slip_map_is_rclpy_s_bytes_both_ways(frame: str, cells: int) -> None:
    """swarm_ros.slip_map.encode / decode: the map's raw CDR, from and to arrays (its cells are
    not message objects), against rclpy's serialization (its padding bytes aside: rclpy leaves
    them as they were in its buffer) and the bag reader's."""
    from rclpy.serialization import deserialize_message, serialize_message
    from swarm_interfaces.msg import SlipMap

    from bringup_scripts.bags.files import typestore
    from formation_core import slipmap
    from swarm_ros.slip_map import cells_of_message, decode, encode, to_message

    grid = slipmap.MapGrid()
    rng = np.random.default_rng(cells)
    m = slipmap.empty_map(grid)
    index = rng.choice(grid.cells, cells, replace=False)
    m.slip[index], m.variance[index] = rng.uniform(1, 2, (cells, 2)), rng.uniform(0, 1e-3, (cells, 2))
    m.stamp[index] = rng.uniform(-5, 9, (cells, 2))
    if cells:
        m.slip[index[0], 1], m.variance[index[0], 1], m.stamp[index[0], 1] = 1.0, np.inf, -np.inf
    ours, msg = encode(m, grid, 1_234_567_890, frame), to_message(m, grid, 1_234_567_890, frame)
    assert deserialize_message(ours, SlipMap) == msg
    theirs = decode(serialize_message(msg))
    assert (theirs.stamp_ns, theirs.frame_id, theirs.columns) == (1_234_567_890, frame, grid.columns)
    for a, b in zip(theirs.cells, cells_of_message(msg), strict=True):
        np.testing.assert_array_equal(a, b)
    typestore().deserialize_cdr(ours, "swarm_interfaces/msg/SlipMap")  # the bag reader's too


def test_a_truncated_slip_map_is_a_cdr_error() -> None:
    from formation_core import slipmap
    from swarm_ros.cdr import CdrError
    from swarm_ros.slip_map import decode, encode

    m = slipmap.empty_map(slipmap.MapGrid())
    m.slip[7], m.variance[7], m.stamp[7] = 1.5, 1e-4, 1.0
    data = encode(m, slipmap.MapGrid(), 2_000_000_000)
    for cut in (len(data) - 1, len(data) - 40, 30):
        with pytest.raises(CdrError):
            decode(data[:cut])
