"""Live view: the in-process Foxglove bridge (real WebSocket client), the marker picture, the
LiveView node in a real rclpy graph, the recorder -> bridge wiring, and the Foxglove layout."""
from __future__ import annotations

import asyncio
import json
import math
import struct
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import websockets
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bringup_scripts.bringup import live_view, topology_file
from bringup_scripts.bringup.live_view import MARKERS_TOPIC, MARKERS_TYPE, FoxgloveBridge, markers
from swarm_ros import convert, dds, qos, topics

REPO = Path(__file__).resolve().parents[1]
SUBPROTOCOL = "foxglove.sdk.v1"
WAIT_S = 5.0  # bound of every single wait on the WebSocket
ODOM = topics.ODOM_TYPE


# --------------------------------------------------------------------------- ws client helpers
class Client:
    """A minimal Foxglove WebSocket client: JSON ops, binary message (1) and time (2) frames."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.server_info: dict[str, Any] | None = None
        self.times: list[int] = []

    @classmethod
    async def connect(cls, port: int) -> Client:
        ws = await asyncio.wait_for(
            websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                               open_timeout=WAIT_S), WAIT_S)
        assert ws.subprotocol == SUBPROTOCOL
        return cls(ws)

    async def handle(self, frame: str | bytes) -> tuple[int, int, bytes] | None:
        """Note a JSON op or time frame; return (subscription id, log time, payload) of messages."""
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in op["channels"]})
            return None
        opcode = frame[0]
        if opcode == 2:  # time: uint64 LE
            self.times.append(struct.unpack_from("<Q", frame, 1)[0])
            return None
        assert opcode == 1, f"unexpected binary opcode {opcode}"
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        return sub_id, log_time, bytes(frame[13:])

    async def until_advertised(self, wanted: set[str]) -> None:
        deadline = time.monotonic() + WAIT_S
        while self.server_info is None or not wanted <= set(self.channels):
            assert time.monotonic() < deadline, f"not advertised: {wanted - set(self.channels)}"
            await self.handle(await asyncio.wait_for(self.ws.recv(), WAIT_S))

    async def subscribe(self, sub_id: int, topic: str) -> None:
        channel_id = self.channels[topic]["id"]
        await self.ws.send(json.dumps({"op": "subscribe",
                                       "subscriptions": [{"id": sub_id, "channelId": channel_id}]}))

    async def messages(self, count: int, timeout_s: float = WAIT_S) -> list[tuple[int, int, bytes]]:
        out: list[tuple[int, int, bytes]] = []
        deadline = time.monotonic() + timeout_s
        while len(out) < count:
            left = deadline - time.monotonic()
            assert left > 0, f"got {len(out)} of {count} messages"
            got = await self.handle(await asyncio.wait_for(self.ws.recv(), left))
            if got is not None:
                out.append(got)
        return out


def decode(channel: dict[str, Any], payload: bytes) -> Any:
    """Deserialize ``payload`` with nothing but the schema the server advertised (as Foxglove)."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    return store.deserialize_cdr(payload, channel["schemaName"])


async def until(predicate, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


def odometry_cdr(k: int) -> bytes:
    from rclpy.serialization import serialize_message

    msg = convert.odometry(k * 20_000_000, (0.1 * k, -0.2 * k, 0.3), 1.0 + k, -0.5, "world",
                           "leader/base_link")
    return serialize_message(msg)


# ----------------------------------------------------------------------------------- (a) bridge
def test_bridge_serves_channels_and_forwards_raw_cdr_to_a_real_client() -> None:
    bridge = FoxgloveBridge(host="127.0.0.1", port=0)
    try:
        assert bridge.port > 0 and bridge.url == f"ws://127.0.0.1:{bridge.port}"
        wanted = {"/leader/odom": ODOM, MARKERS_TOPIC: MARKERS_TYPE}
        bridge.add_topics(wanted)
        bridge.add_topic("/leader/odom", ODOM)  # idempotent
        with pytest.raises(ValueError, match="already bridged"):
            bridge.add_topic("/leader/odom", topics.VECTOR_TYPE)
        with pytest.raises(ValueError, match="unknown message type"):
            bridge.add_topic("/x", "nope_msgs/msg/Nope")
        sent = [odometry_cdr(k) for k in range(1, 4)]

        async def scenario() -> tuple[Client, list[tuple[int, int, bytes]]]:
            client = await Client.connect(bridge.port)
            try:
                await client.until_advertised(set(wanted))
                assert client.server_info is not None and "time" in client.server_info["capabilities"]
                await client.subscribe(42, "/leader/odom")
                await until(lambda: bridge.has_subscribers("/leader/odom"))
                assert not bridge.has_subscribers(MARKERS_TOPIC)
                bridge.forward("/not/bridged", b"\x00\x01\x00\x00", 1)  # ignored
                bridge.forward(MARKERS_TOPIC, b"\x00\x01\x00\x00", 2)  # nobody subscribed: not sent
                for k, data in enumerate(sent, start=1):
                    bridge.forward("/leader/odom", data, k * 1_000_000_000)
                got = await client.messages(len(sent))
                # nothing else arrives (the markers message was not subscribed)
                with pytest.raises(asyncio.TimeoutError):
                    while True:
                        assert await client.handle(await asyncio.wait_for(client.ws.recv(), 0.3)) is None
                return client, got
            finally:
                await client.ws.close()

        client, got = asyncio.run(scenario())
        for topic, msgtype in wanted.items():
            channel = client.channels[topic]
            assert channel["encoding"] == "cdr"
            assert channel["schemaEncoding"] == "ros2msg"
            assert channel["schemaName"] == msgtype
            assert channel["schema"] == live_view._msgdef(msgtype)
            assert "MSG: std_msgs/Header" in channel["schema"]
        assert [g[0] for g in got] == [42, 42, 42]
        assert [g[1] for g in got] == [1_000_000_000, 2_000_000_000, 3_000_000_000]
        assert [g[2] for g in got] == sent  # the very CDR bytes
        msg = decode(client.channels["/leader/odom"], got[2][2])
        assert msg.header.frame_id == "world" and msg.child_frame_id == "leader/base_link"
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == pytest.approx((0.3, -0.6))
        assert msg.twist.twist.linear.x == pytest.approx(4.0)
        assert client.times and client.times[-1] == 3_000_000_000  # sim time told to the client
    finally:
        bridge.close()
    bridge.close()  # idempotent
    bridge.forward("/leader/odom", sent[0], 5)  # closed: ignored, no error
    with pytest.raises(RuntimeError):
        bridge.add_topic("/y", ODOM)

    async def refused() -> None:
        with pytest.raises((OSError, websockets.exceptions.InvalidHandshake, asyncio.TimeoutError)):
            ws = await asyncio.wait_for(
                websockets.connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=[SUBPROTOCOL],
                                   open_timeout=1.0), 2.0)
            await ws.close()

    asyncio.run(refused())


def test_two_bridges_do_not_share_channels_and_a_busy_port_fails() -> None:
    with FoxgloveBridge(port=0) as a, FoxgloveBridge(port=0) as b:
        a.add_topic("/a", ODOM)
        b.add_topic("/b", ODOM)
        assert a.port != b.port

        async def advertised(port: int) -> set[str]:
            client = await Client.connect(port)
            try:
                await client.until_advertised(set())
                await asyncio.sleep(0.2)  # any further advertise would come now
                with pytest.raises(asyncio.TimeoutError):
                    while True:
                        await client.handle(await asyncio.wait_for(client.ws.recv(), 0.2))
                return set(client.channels)
            finally:
                await client.ws.close()

        assert asyncio.run(advertised(a.port)) == {"/a"}
        assert asyncio.run(advertised(b.port)) == {"/b"}
        with pytest.raises(RuntimeError, match="in use|bind"):
            FoxgloveBridge(port=a.port)


# ---------------------------------------------------------------------------------- (b) markers
def triangle_inputs() -> dict[str, Any]:
    topo = topology_file.load("triangle.yaml")
    return {
        "topology": topo,
        "robots": [r.name for r in topo.robots],
        "leader": topo.leader.name,
        "edges": topo.edges,
        "poses": {"leader": (1.0, 2.0, 0.5), "f1": (0.6, 2.1, 0.4), "f2": (0.2, 1.7, -0.3),
                  "f3": (0.6, 1.5, 3.0)},
        "reference": (1.05, 2.02, 0.45),
        "offsets": {"f1": (-0.4, 0.1), "f2": (-0.8, -0.3), "f3": (-0.4, -0.5)},
        "slips": {"leader": (1.5, 1.5), "f1": (1.2, 1.3), "f2": (1.49, 1.51), "f3": (1.0, 1.0)},
    }


def _by(ma: Any) -> dict[tuple[str, int], Any]:
    return {(m.ns, m.id): m for m in ma.markers}


def _all_finite(ma: Any) -> bool:
    values: list[float] = []
    for m in ma.markers:
        p, o, s, c = m.pose.position, m.pose.orientation, m.scale, m.color
        values += [p.x, p.y, p.z, o.x, o.y, o.z, o.w, s.x, s.y, s.z, c.r, c.g, c.b, c.a]
        values += [v for pt in m.points for v in (pt.x, pt.y, pt.z)]
        values += [v for col in m.colors for v in (col.r, col.g, col.b, col.a)]
    return all(math.isfinite(v) for v in values)


def test_markers_of_the_triangle() -> None:
    from visualization_msgs.msg import Marker

    t = triangle_inputs()
    ma = markers(t["robots"], t["leader"], t["edges"], t["poses"], reference=t["reference"],
                 offsets=t["offsets"], slips=t["slips"], stamp_ns=12_340_000_000)
    counts = Counter(m.ns for m in ma.markers)
    assert counts == {"robots": 4, "bodies": 4, "labels": 4, "slots": 3, "slot_lines": 3,
                      "reference": 1, "edges": 1}
    assert set(counts) == set(live_view.NAMESPACES)
    assert len({(m.ns, m.id) for m in ma.markers}) == len(ma.markers)  # stable, unique keys
    assert _all_finite(ma)
    for m in ma.markers:
        assert m.header.frame_id == "world"
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12, 340_000_000)
        assert m.action == Marker.ADD
    by = _by(ma)
    for k, name in enumerate(t["robots"]):
        x, y, th = t["poses"][name]
        for ns, kind in (("robots", Marker.ARROW), ("bodies", Marker.CYLINDER),
                         ("labels", Marker.TEXT_VIEW_FACING)):
            m = by[(ns, k)]
            assert m.type == kind
            assert (m.pose.position.x, m.pose.position.y) == pytest.approx((x, y), abs=1e-12)
        o = by[("robots", k)].pose.orientation
        assert 2.0 * math.atan2(o.z, o.w) == pytest.approx(th)
        assert by[("labels", k)].pose.position.z > by[("robots", k)].pose.position.z
    assert by[("labels", 2)].text == "f2  mu 1.49/1.51"
    assert by[("labels", 0)].text == "leader  mu 1.50/1.50"
    # robot colours differ; the reference has its own
    colours = {(round(by[("robots", k)].color.r, 3), round(by[("robots", k)].color.g, 3))
               for k in range(4)}
    assert len(colours) == 4
    ref = by[("reference", 0)]
    assert ref.type == Marker.ARROW
    assert (ref.color.r, ref.color.g) not in colours
    assert (ref.pose.position.x, ref.pose.position.y) == pytest.approx(t["reference"][:2])
    lx, ly, _ = t["poses"]["leader"]
    for k, name in enumerate(t["robots"][1:], start=1):
        slot = by[("slots", k)]
        assert slot.type == Marker.SPHERE and slot.color.a < 1.0
        dx, dy = t["offsets"][name]
        assert (slot.pose.position.x, slot.pose.position.y) == pytest.approx((lx + dx, ly + dy))
        line = by[("slot_lines", k)]
        assert line.type == Marker.LINE_STRIP and len(line.points) == 2
        assert (line.points[0].x, line.points[0].y) == pytest.approx(t["poses"][name][:2])
        assert (line.points[1].x, line.points[1].y) == pytest.approx((lx + dx, ly + dy))
    edges = by[("edges", 0)]
    assert edges.type == Marker.LINE_LIST
    assert len(edges.points) == 2 * len(t["edges"]) == 8
    assert len(edges.colors) == len(edges.points)
    for n, (j, i) in enumerate(t["edges"]):
        start, end = edges.points[2 * n], edges.points[2 * n + 1]
        assert (start.x, start.y) == pytest.approx(t["poses"][j][:2])
        assert (end.x, end.y) == pytest.approx(t["poses"][i][:2])


def test_markers_leave_out_what_is_unknown_or_not_finite() -> None:
    t = triangle_inputs()
    poses = dict(t["poses"])
    poses["f3"] = (math.nan, 0.0, 0.0)
    del poses["f2"]
    ma = markers(t["robots"], t["leader"], t["edges"], poses,
                 offsets={"f1": (-0.4, 0.1), "f2": (-0.8, -0.3), "f3": (math.inf, 0.0)},
                 slips={"f1": (math.nan, 1.0)})
    counts = Counter(m.ns for m in ma.markers)
    # leader and f1 drawn; f2 has a slot but no line; f3's offset is not finite; edge leader -> f1 only
    assert counts == {"robots": 2, "bodies": 2, "labels": 2, "slots": 2, "slot_lines": 1, "edges": 1}
    assert len(_by(ma)[("edges", 0)].points) == 2
    assert _by(ma)[("labels", 1)].text == "f1"
    assert _all_finite(ma)
    # nothing known yet: nothing drawn (and no empty LINE_LIST)
    assert len(markers(t["robots"], t["leader"], t["edges"], {}).markers) == 0


def test_bridge_topics_are_the_recorded_ones_plus_the_markers() -> None:
    from bringup_scripts.bringup import plan

    topo = topology_file.load("triangle.yaml")
    got = live_view.bridge_topics(topo)
    assert got == {**plan.recorded_topics(topo), MARKERS_TOPIC: MARKERS_TYPE}
    for msgtype in set(got.values()):
        assert live_view._msgdef(msgtype)  # every type has a schema


# ----------------------------------------------------------------------------- (c) graph node
def _fake_swarm(rclpy_node_cls: Any, context: Any, inputs: dict[str, Any]) -> Any:
    """A node that publishes what a triangle run would: odometry, reference, offsets, slips."""
    from geometry_msgs.msg import Vector3Stamped
    from nav_msgs.msg import Odometry

    class FakeSwarm(rclpy_node_cls):
        def __init__(self) -> None:
            super().__init__("fake_swarm", context=context)
            self.t_ns = 0
            self.pubs: dict[str, Any] = {}
            for name in inputs["robots"]:
                self.pubs[f"/{name}/odom"] = self.create_publisher(Odometry, f"/{name}/odom", qos.STATE)
                self.pubs[f"/{name}/slip_estimate"] = self.create_publisher(
                    Vector3Stamped, f"/{name}/slip_estimate", qos.STATE)
                if name != inputs["leader"]:
                    self.pubs[f"/{name}/formation_offset"] = self.create_publisher(
                        Vector3Stamped, f"/{name}/formation_offset", qos.STATE)
            self.pubs["/leader/reference"] = self.create_publisher(Odometry, "/leader/reference",
                                                                   qos.STATE)

        def tick(self) -> None:
            self.t_ns += 20_000_000
            t = self.t_ns
            # followers first, the leader (which drives the markers) last
            for name in reversed(inputs["robots"]):
                self.pubs[f"/{name}/slip_estimate"].publish(convert.vector3(t, inputs["slips"][name]))
                if name != inputs["leader"]:
                    self.pubs[f"/{name}/formation_offset"].publish(
                        convert.vector3(t, inputs["offsets"][name]))
                if name == inputs["leader"]:
                    self.pubs["/leader/reference"].publish(
                        convert.odometry(t, inputs["reference"], 0.0, 0.0, "world", "reference"))
                self.pubs[f"/{name}/odom"].publish(
                    convert.odometry(t, inputs["poses"][name], 0.0, 0.0, "world", f"{name}/base_link"))

    return FakeSwarm()


@pytest.mark.graph
def test_live_view_node_publishes_markers_from_the_graph(domain_id: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    dds.configure(domain_id)
    t = triangle_inputs()
    # offsets other than the topology's: the slots must come from formation_offset
    t["offsets"] = {"f1": (-0.5, 0.2), "f2": (-0.9, -0.4), "f3": (-0.3, -0.6)}
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Any] = []
    try:
        view = live_view.LiveView(t["topology"], period_s=0.1, context=context)
        fake = _fake_swarm(Node, context, t)
        probe = Node("marker_probe", context=context)
        nodes += [view, fake, probe]
        assert view.get_name() == "swarm_live_view" and view.get_namespace() == "/"
        received: list[Any] = []
        probe.create_subscription(MarkerArray, MARKERS_TOPIC, received.append, qos.STATE)
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 20.0
        complete = None
        while complete is None:
            assert time.monotonic() < deadline, f"no complete MarkerArray ({len(received)} received)"
            fake.tick()
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.005)
            complete = next((ma for ma in received if len(ma.markers) == 20), None)
        # a few more ticks, to judge the rate
        for _ in range(30):
            fake.tick()
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.005)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)

    by = _by(complete)
    assert Counter(ns for ns, _ in by) == {"robots": 4, "bodies": 4, "labels": 4, "slots": 3,
                                           "slot_lines": 3, "reference": 1, "edges": 1}
    assert _all_finite(complete)
    for k, name in enumerate(t["robots"]):
        x, y, _ = t["poses"][name]
        assert (by[("robots", k)].pose.position.x, by[("robots", k)].pose.position.y) == \
            pytest.approx((x, y))
    lx, ly, _ = t["poses"]["leader"]
    for k, name in enumerate(t["robots"][1:], start=1):
        dx, dy = t["offsets"][name]
        assert (by[("slots", k)].pose.position.x, by[("slots", k)].pose.position.y) == \
            pytest.approx((lx + dx, ly + dy))
    assert by[("labels", 2)].text == "f2  mu 1.49/1.51"
    assert (by[("reference", 0)].pose.position.x, by[("reference", 0)].pose.position.y) == \
        pytest.approx(t["reference"][:2])
    assert len(by[("edges", 0)].points) == 8
    # at most one MarkerArray per 0.1 s of message (leader odometry) time, on its stamps
    stamps = [convert.stamp_ns(ma.markers[0].header.stamp) for ma in received if ma.markers]
    assert len(stamps) >= 3
    assert all(s % 20_000_000 == 0 for s in stamps)
    assert all(b - a >= 100_000_000 for a, b in zip(stamps, stamps[1:], strict=False))


# ------------------------------------------------------- (d) recorder -> bridge -> client, live
@pytest.mark.graph
def test_recorder_hook_feeds_the_bridge_with_the_live_markers(domain_id: int, tmp_path: Path) -> None:
    """The wiring the supervisor uses: Recorder(on_message=...) -> bridge.forward, LiveView in the
    same executor; a WebSocket client receives /swarm/markers and decodes it with the advertised
    schema alone."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from bringup_scripts.bags.recorder import Recorder
    from bringup_scripts.bags.writer import BagWriter

    dds.configure(domain_id)
    t = triangle_inputs()
    expected = live_view.bridge_topics(t["topology"])
    bridge = FoxgloveBridge(port=0)
    bridge.add_topics(expected)
    writer = BagWriter(tmp_path / "bag")
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Any] = []
    stop = threading.Event()
    forwarded: Counter[str] = Counter()
    spinner = None
    try:
        view = live_view.LiveView(t["topology"], context=context)
        fake = _fake_swarm(Node, context, t)

        def on_message(topic: str, data: bytes) -> None:
            forwarded[topic] += 1
            bridge.forward(topic, data, fake.t_ns)

        recorder = Recorder(writer, expected, log_time_ns=lambda: fake.t_ns, on_message=on_message,
                            context=context)
        nodes += [view, fake, recorder]
        for node in nodes:
            executor.add_node(node)
        fake.create_timer(0.02, fake.tick)

        def spin() -> None:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.02)

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()

        async def scenario() -> tuple[Client, list[tuple[int, int, bytes]]]:
            client = await Client.connect(bridge.port)
            try:
                await client.until_advertised({MARKERS_TOPIC, "/leader/odom"})
                await client.subscribe(1, MARKERS_TOPIC)
                return client, await client.messages(2, timeout_s=20.0)
            finally:
                await client.ws.close()

        client, got = asyncio.run(scenario())
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(timeout=5.0)
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        writer.close()
        bridge.close()
    assert spinner is not None and not spinner.is_alive()
    assert forwarded[MARKERS_TOPIC] >= 2 and forwarded["/leader/odom"] > forwarded[MARKERS_TOPIC]
    channel = client.channels[MARKERS_TOPIC]
    assert (channel["schemaName"], channel["encoding"]) == (MARKERS_TYPE, "cdr")
    for sub_id, log_time, payload in got:
        assert sub_id == 1 and log_time > 0
        ma = decode(channel, payload)
        names = Counter(m.ns for m in ma.markers)
        assert names["robots"] >= 1 and all(m.header.frame_id == "world" for m in ma.markers)
    last = decode(channel, got[-1][2])
    labels = {m.id: m.text for m in last.markers if m.ns == "labels"}
    assert labels.get(2) == "f2  mu 1.49/1.51"


# ---------------------------------------------------------------------------------- (e) layout
def test_foxglove_layout_is_valid_and_shows_markers_errors_slips_and_raw_messages() -> None:
    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    configs = layout["configById"]

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert node["direction"] in ("row", "column")
        assert 0 < node.get("splitPercentage", 50) < 100
        return leaves(node["first"]) + leaves(node["second"])

    panels = leaves(layout["layout"])
    assert sorted(panels) == sorted(configs)  # every panel placed once, every placed one configured
    kinds = {p.split("!", 1)[0]: p for p in panels}
    assert {"3D", "Plot", "RawMessages"} <= set(kinds)
    three_d = configs[kinds["3D"]]
    assert three_d["followTf"] == "world"
    assert three_d["topics"][MARKERS_TOPIC]["visible"] is True
    paths = {s["value"] for p in panels if p.startswith("Plot!") for s in configs[p]["paths"]}
    for f in ("f1", "f2", "f3"):
        assert f"/{f}/formation_error.vector.x" in paths and f"/{f}/formation_error.vector.y" in paths
    for r in ("leader", "f1", "f2", "f3"):
        assert f"/{r}/slip_estimate.vector.x" in paths and f"/{r}/slip_estimate.vector.y" in paths
    for p in panels:
        if p.startswith("Plot!"):
            assert all(s["enabled"] and s["timestampMethod"] == "receiveTime"
                       for s in configs[p]["paths"])
    # every plotted topic is one a triangle run publishes
    recorded = live_view.bridge_topics(topology_file.load("triangle.yaml"))
    assert {v.split(".", 1)[0] for v in paths} <= set(recorded)
    assert configs[kinds["RawMessages"]]["topicPath"] in recorded
