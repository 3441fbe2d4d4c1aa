"""Live view of a running swarm in Foxglove: an in-process foxglove_bridge and a marker publisher.

- :class:`FoxgloveBridge` does what ``foxglove_bridge`` does on a full ROS install, in this process:
  a Foxglove WebSocket server (``foxglove-sdk``, protocol ``foxglove.sdk.v1``) with one channel per
  ROS topic (``cdr`` messages, ``ros2msg`` schemas from the rosbags Jazzy typestore, as in the bags),
  fed with the very CDR bytes the recorder's raw subscriptions receive. No deserialisation.
- :class:`LiveView` is a node that turns odometry, slots and slip estimates into one
  ``visualization_msgs/MarkerArray`` on ``/swarm/markers``, at most every ``period_s`` of message
  time (driven by the leader's odometry stamps: it works on simulated time without timers).
- :func:`markers` builds that MarkerArray from plain numbers (testable without a graph).

``docs/foxglove_layout.json`` is a Foxglove layout for these topics (3D, plots, raw messages).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from functools import cache, partial
from typing import Any

import foxglove
from foxglove.websocket import Capability
from geometry_msgs.msg import Point, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from bringup_scripts.bags import files
from bringup_scripts.bringup import plan
from formation_core.angles import quaternion_from_yaw
from formation_core.topology import Role, Topology
from swarm_ros import convert, params, qos, topics

__all__ = ["DEFAULT_PORT", "FRAME_ID", "MARKERS_TOPIC", "MARKERS_TYPE", "NAMESPACES",
           "FoxgloveBridge", "LiveView", "bridge_topics", "markers"]

DEFAULT_PORT = 8765  # foxglove_bridge's default
MARKERS_TOPIC = "/swarm/markers"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
FRAME_ID = "world"  # the odometry frame
NODE_NAME = "swarm_live_view"


# ------------------------------------------------------------------------------------ bridge
@cache
def _msgdef(msgtype: str) -> str:
    """Full concatenated ``ros2msg`` definition of ``msgtype`` (what rosbag2 and the bags store)."""
    return files.typestore().generate_msgdef(msgtype, ros_version=2)[0]


def bridge_topics(topology: Topology) -> dict[str, str]:
    """Every topic worth bridging for a run of ``topology``: the recorded ones plus the markers."""
    return {**plan.recorded_topics(topology), MARKERS_TOPIC: MARKERS_TYPE}


class FoxgloveBridge:
    """A Foxglove WebSocket server that republishes raw CDR messages of ROS topics.

    ``port=0`` picks a free port; :attr:`port` is the one bound. The server has its own foxglove
    ``Context``, so several bridges (or other foxglove users) in one process do not share channels.
    With ``sim_time`` (default) it advertises the ``time`` capability and tells clients the latest
    log time it has forwarded, as foxglove_bridge does with ``use_sim_time``.

    Raises ``RuntimeError`` (foxglove's ``FoxgloveError``) when the port cannot be bound.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *, name: str = "slipswarm",
                 sim_time: bool = True) -> None:
        self.host = host
        self._context = foxglove.Context()
        self._server = foxglove.start_server(
            name=name, host=host, port=port, context=self._context,
            capabilities=[Capability.Time] if sim_time else [],
        )
        self.port: int = self._server.port
        self._sim_time = sim_time
        self._time_ns = -1
        self._channels: dict[str, foxglove.Channel] = {}
        self._types: dict[str, str] = {}
        self._closed = False

    @property
    def url(self) -> str:
        """``ws://host:port``: what to open in Foxglove (Open connection > Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    @property
    def topics(self) -> dict[str, str]:
        """Bridged topic -> ROS type."""
        return dict(self._types)

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Advertise ``topic`` (ROS type ``nav_msgs/msg/Odometry`` style) to clients.

        Idempotent for the same type. ``ValueError`` for another type than the known one, or a type
        the Jazzy typestore does not know; ``RuntimeError`` once closed.
        """
        if self._closed:
            raise RuntimeError("FoxgloveBridge is closed")
        known = self._types.get(topic)
        if known is not None:
            if known != msgtype:
                raise ValueError(f"topic {topic} already bridged as {known}, not {msgtype}")
            return
        try:
            definition = _msgdef(msgtype)
        except Exception as exc:  # rosbags raises several types for unknown msgtypes
            raise ValueError(f"unknown message type {msgtype!r} for {topic}: {exc}") from None
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode())
        self._channels[topic] = foxglove.Channel(topic, message_encoding="cdr", schema=schema,
                                                 context=self._context)
        self._types[topic] = msgtype

    def add_topics(self, topic_types: Mapping[str, str]) -> None:
        for topic, msgtype in topic_types.items():
            self.add_topic(topic, msgtype)

    def forward(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Send one serialized message (CDR with its 4-byte encapsulation header, as rclpy's
        ``raw=True`` subscriptions deliver it) to the subscribed clients. Topics never added are
        ignored; so is everything once closed. Cheap: meant for the recorder's hot path."""
        channel = self._channels.get(topic)
        if channel is None:
            return
        if self._sim_time and log_time_ns > self._time_ns:
            self._time_ns = log_time_ns
            self._server.broadcast_time(log_time_ns)
        channel.log(data if type(data) is bytes else bytes(data), log_time=log_time_ns)

    def has_subscribers(self, topic: str) -> bool:
        """Whether some client currently subscribes to ``topic``."""
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def app_url(self) -> str | None:
        """A https://app.foxglove.dev link that opens this server (None once closed)."""
        return None if self._closed else self._server.app_url()

    def close(self) -> None:
        """Unadvertise every channel and stop the server. Idempotent."""
        if self._closed:
            return
        self._closed = True
        channels, self._channels = self._channels, {}
        for channel in channels.values():
            channel.close()
        self._server.stop()

    def __enter__(self) -> FoxgloveBridge:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# ----------------------------------------------------------------------------------- markers
# namespace -> what; ids inside a namespace are the robot's index in the topology (0 = first robot)
NAMESPACES = {
    "robots": "ARROW at each robot's pose (heading), robot colour",
    "bodies": "CYLINDER under each robot's arrow, robot colour",
    "labels": "TEXT_VIEW_FACING above each robot: name and slip estimate (left/right)",
    "slots": "SPHERE at each follower's formation slot (leader position + offset), translucent",
    "slot_lines": "LINE_STRIP from each follower to its slot",
    "reference": "ARROW at the leader's reference robot R_r (id 0), grey",
    "edges": "LINE_LIST of the communication edges j -> i (id 0), coloured from j's to i's colour",
}

# tab10 without its grey (the reference robot's colour)
PALETTE = ((0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173),
           (0.839, 0.153, 0.157), (0.580, 0.404, 0.741), (0.549, 0.337, 0.294),
           (0.890, 0.467, 0.761), (0.737, 0.741, 0.133), (0.090, 0.745, 0.812))
REFERENCE_COLOUR = (0.62, 0.62, 0.62, 0.85)
TEXT_COLOUR = (1.0, 1.0, 1.0, 1.0)

ARROW_LENGTH_M = 0.25
BODY_HEIGHT_M = 0.06
SLOT_DIAMETER_M = 0.08
LINE_WIDTH_M = 0.01
TEXT_HEIGHT_M = 0.07
TEXT_Z_M = 0.30


def _colour(rgb: Sequence[float], alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _marker(ns: str, ident: int, kind: int, stamp: Any, frame_id: str) -> Marker:
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = ident
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    return m


def _place(m: Marker, x: float, y: float, z: float, theta: float = 0.0) -> None:
    m.pose.position.x, m.pose.position.y, m.pose.position.z = float(x), float(y), float(z)
    qx, qy, qz, qw = quaternion_from_yaw(theta)
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw


def markers(
    robots: Sequence[str],
    leader: str,
    edges: Iterable[tuple[str, str]],
    poses: Mapping[str, Sequence[float]],
    *,
    reference: Sequence[float] | None = None,
    offsets: Mapping[str, Sequence[float]] | None = None,
    slips: Mapping[str, Sequence[float]] | None = None,
    stamp_ns: int = 0,
    frame_id: str = FRAME_ID,
    body_radius_m: float = 0.12,
) -> MarkerArray:
    """The swarm's picture as one MarkerArray (see :data:`NAMESPACES`).

    ``robots``: every robot name in a fixed order (it fixes marker ids and colours); ``poses``:
    robot -> (x, y, theta) in ``frame_id``; ``reference``: (x, y, theta) of R_r; ``offsets``:
    follower -> (dx, dy) slot offset from the leader, world frame; ``slips``: robot ->
    (mu_left, mu_right); ``edges``: (j, i) pairs, i hears j. Robots without a finite pose are left
    out (and the edges, slots and lines that need them); non-finite offsets and slips likewise.
    """
    offsets = offsets or {}
    slips = slips or {}
    stamp = convert.to_stamp(int(stamp_ns))
    known = {n: (float(p[0]), float(p[1]), float(p[2])) for n, p in poses.items()
             if len(p) >= 3 and _finite(float(p[0]), float(p[1]), float(p[2]))}
    index = {name: k for k, name in enumerate(robots)}
    out = MarkerArray()
    add = out.markers.append

    for name in robots:
        if name not in known:
            continue
        k = index[name]
        x, y, th = known[name]
        rgb = PALETTE[k % len(PALETTE)]

        body = _marker("bodies", k, Marker.CYLINDER, stamp, frame_id)
        _place(body, x, y, 0.5 * BODY_HEIGHT_M, th)
        d = 2.0 * float(body_radius_m)
        body.scale.x, body.scale.y, body.scale.z = d, d, BODY_HEIGHT_M
        body.color = _colour(rgb, 0.55)
        add(body)

        arrow = _marker("robots", k, Marker.ARROW, stamp, frame_id)
        _place(arrow, x, y, BODY_HEIGHT_M + 0.01, th)
        arrow.scale.x, arrow.scale.y, arrow.scale.z = ARROW_LENGTH_M, 0.035, 0.07
        arrow.color = _colour(rgb)
        add(arrow)

        label = _marker("labels", k, Marker.TEXT_VIEW_FACING, stamp, frame_id)
        _place(label, x, y, TEXT_Z_M)
        label.scale.z = TEXT_HEIGHT_M
        label.color = _colour(TEXT_COLOUR, TEXT_COLOUR[3])
        slip = slips.get(name)
        if slip is not None and len(slip) >= 2 and _finite(float(slip[0]), float(slip[1])):
            label.text = f"{name}  mu {float(slip[0]):.2f}/{float(slip[1]):.2f}"
        else:
            label.text = name
        add(label)

    if leader in known:
        lx, ly, _ = known[leader]
        for name in robots:
            offset = offsets.get(name)
            if name == leader or offset is None or len(offset) < 2:
                continue
            sx, sy = lx + float(offset[0]), ly + float(offset[1])
            if not _finite(sx, sy):
                continue
            k = index[name]
            rgb = PALETTE[k % len(PALETTE)]
            slot = _marker("slots", k, Marker.SPHERE, stamp, frame_id)
            _place(slot, sx, sy, 0.5 * SLOT_DIAMETER_M)
            slot.scale.x = slot.scale.y = slot.scale.z = SLOT_DIAMETER_M
            slot.color = _colour(rgb, 0.4)
            add(slot)
            if name in known:
                x, y, _ = known[name]
                line = _marker("slot_lines", k, Marker.LINE_STRIP, stamp, frame_id)
                line.scale.x = LINE_WIDTH_M
                line.color = _colour(rgb, 0.7)
                line.points = [Point(x=x, y=y, z=0.02), Point(x=sx, y=sy, z=0.02)]
                add(line)

    if reference is not None and len(reference) >= 3:
        rx, ry, rth = (float(c) for c in reference[:3])
        if _finite(rx, ry, rth):
            ref = _marker("reference", 0, Marker.ARROW, stamp, frame_id)
            _place(ref, rx, ry, 0.02, rth)
            ref.scale.x, ref.scale.y, ref.scale.z = ARROW_LENGTH_M, 0.03, 0.06
            ref.color = _colour(REFERENCE_COLOUR[:3], REFERENCE_COLOUR[3])
            add(ref)

    points: list[Point] = []
    colours: list[ColorRGBA] = []
    for j, i in edges:
        if j in known and i in known:
            for name in (j, i):
                x, y, _ = known[name]
                points.append(Point(x=x, y=y, z=0.01))
                colours.append(_colour(PALETTE[index.get(name, 0) % len(PALETTE)], 0.8))
    if points:
        line_list = _marker("edges", 0, Marker.LINE_LIST, stamp, frame_id)
        line_list.scale.x = LINE_WIDTH_M
        line_list.color = _colour((1.0, 1.0, 1.0), 0.8)
        line_list.points = points
        line_list.colors = colours
        add(line_list)
    return out


# -------------------------------------------------------------------------------------- node
VIEW_QOS = QoSProfile(  # a viewer wants fresh data, not every message: best effort, shallow
    history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


class LiveView(Node):
    """Subscribes to every robot's ``odom`` and ``slip_estimate``, the leader's ``reference`` and the
    followers' ``formation_offset``; publishes :func:`markers` on ``/swarm/markers`` when a leader
    odometry stamp is ``period_s`` or more past the last published one (or goes back in time).

    Until a follower's first ``formation_offset`` arrives its slot comes from the topology's
    offset (turned by the leader's heading when the follower's ``offset_frame`` is ``leader``).
    """

    def __init__(self, topology: Topology, period_s: float = 0.1, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        if not period_s >= 0.0:
            raise ValueError(f"period_s must be >= 0, got {period_s}")
        self._robots = tuple(r.name for r in topology.robots)
        self._leader = topology.leader.name
        self._edges = tuple(topology.edges)
        self._body_radius = max(r.wheel.half_track_m for r in topology.robots) + 0.02
        self._period_ns = int(round(period_s * convert.NS_PER_S))
        default_frame = str(params.node_defaults(params.FOLLOWER).get("offset_frame", "world"))
        self._initial_offsets = {
            r.name: (r.offset, str(r.controller_overrides.get("offset_frame", default_frame)))
            for r in topology.followers if r.offset is not None
        }
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._slips: dict[str, tuple[float, float]] = {}
        self._offsets: dict[str, tuple[float, float]] = {}
        self._reference: tuple[float, float, float] | None = None
        self._last_ns: int | None = None
        self.published = 0

        self._pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, qos.STATE)
        for robot in topology.robots:
            name = robot.name
            self.create_subscription(Odometry, topics.qualified(name, topics.ODOM),
                                     partial(self._on_odom, name), VIEW_QOS)
            self.create_subscription(Vector3Stamped, topics.qualified(name, topics.SLIP_ESTIMATE),
                                     partial(self._on_slip, name), VIEW_QOS)
            if robot.role is Role.LEADER and robot.reference is not None:
                self.create_subscription(Odometry, topics.qualified(name, topics.REFERENCE),
                                         self._on_reference, VIEW_QOS)
            elif robot.role is Role.FOLLOWER:
                self.create_subscription(
                    Vector3Stamped, topics.qualified(name, topics.FORMATION_OFFSET),
                    partial(self._on_offset, name), VIEW_QOS)

    # -- callbacks
    def _on_odom(self, name: str, msg: Odometry) -> None:
        stamp, pose, _, _ = convert.odometry_state(msg)
        self._poses[name] = (float(pose[0]), float(pose[1]), float(pose[2]))
        if name != self._leader:
            return
        if self._last_ns is None or stamp - self._last_ns >= self._period_ns or stamp < self._last_ns:
            self.publish_markers(stamp)

    def _on_reference(self, msg: Odometry) -> None:
        _, pose, _, _ = convert.odometry_state(msg)
        self._reference = (float(pose[0]), float(pose[1]), float(pose[2]))

    def _on_slip(self, name: str, msg: Vector3Stamped) -> None:
        self._slips[name] = (float(msg.vector.x), float(msg.vector.y))

    def _on_offset(self, name: str, msg: Vector3Stamped) -> None:
        self._offsets[name] = (float(msg.vector.x), float(msg.vector.y))

    # -- output
    def current_offsets(self) -> dict[str, tuple[float, float]]:
        """World-frame slot offsets: the followers' own, else the topology's."""
        out: dict[str, tuple[float, float]] = {}
        leader_pose = self._poses.get(self._leader)
        for name, (offset, frame) in self._initial_offsets.items():
            if frame == "leader":
                if leader_pose is None:
                    continue
                c, s = math.cos(leader_pose[2]), math.sin(leader_pose[2])
                out[name] = (c * offset[0] - s * offset[1], s * offset[0] + c * offset[1])
            else:
                out[name] = (float(offset[0]), float(offset[1]))
        out.update(self._offsets)
        return out

    def build(self, stamp_ns: int) -> MarkerArray:
        return markers(self._robots, self._leader, self._edges, self._poses,
                       reference=self._reference, offsets=self.current_offsets(), slips=self._slips,
                       stamp_ns=stamp_ns, body_radius_m=self._body_radius)

    def publish_markers(self, stamp_ns: int) -> None:
        """Publish the current picture now, stamped ``stamp_ns``."""
        self._pub.publish(self.build(stamp_ns))
        self._last_ns = stamp_ns
        self.published += 1
