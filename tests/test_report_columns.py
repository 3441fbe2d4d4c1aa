"""``swarm report`` reads a topic whose messages share one layout as numpy columns
(``cdr.odometry_columns``, ``cdr.vector3_stamped_columns``): the series must be the ones the
message-by-message decoder gives, bit for bit, and a topic of mixed layouts must fall back."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bringup_scripts.bags.writer import BagWriter
from bringup_scripts.report import metrics as report
from swarm_ros import cdr, topics

TS = get_typestore(Stores.ROS2_JAZZY)
N = 300


def _odometry(i: int, frame: str, quaternion: tuple[float, float, float, float]) -> bytes:
    t = TS.types
    stamp = t["builtin_interfaces/msg/Time"](sec=i // 7, nanosec=(i * 123_456_789) % 10**9)
    qx, qy, qz, qw = quaternion
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=0.1 * i, y=-0.2 * i, z=0.3),
        orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    twist = t["geometry_msgs/msg/Twist"](
        linear=t["geometry_msgs/msg/Vector3"](x=0.5 + i, y=1.0, z=2.0),
        angular=t["geometry_msgs/msg/Vector3"](x=3.0, y=4.0, z=-0.01 * i))
    cov = np.arange(36, dtype=np.float64)
    msg = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame), child_frame_id="base",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov))
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(7)
    path = tmp_path_factory.mktemp("columns") / "bag"
    with BagWriter(path, chunk_size=8192) as w:
        for topic, msgtype in (("/a/odom", topics.ODOM_TYPE), ("/b/odom", topics.ODOM_TYPE),
                               ("/a/formation_error", topics.VECTOR_TYPE)):
            w.add_topic(topic, msgtype)
        for i in range(N):
            # any quaternion: unit, not unit, zero, huge (the report's theta takes them as is)
            q = tuple(float(c) for c in rng.normal(0.0, [1.0, 0.1, 1.0, 1.0][i % 4] * 10.0, 4))
            if i % 50 == 0:
                q = (0.0, 0.0, 0.0, 0.0)
            log = 1_000 + 10 * i
            w.write("/a/odom", log, _odometry(i, "odom", q))
            # mixed frame ids: one layout per message, read one by one
            w.write("/b/odom", log + 1, _odometry(i, "odom" if i % 3 else "map", q))
            w.write("/a/formation_error", log + 2, cdr.encode_vector3_stamped(
                (N - i) * 7_000_001, *rng.normal(0.0, 1.0, 3).tolist(), "base"))
    return path


def test_column_series_equal_message_by_message_ones(bag: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    fast = report.load_series(bag)
    monkeypatch.setattr(report, "_columns", lambda msgtype, datas: None)
    slow = report.load_series(bag)
    assert list(fast) == list(slow) == ["/a/odom", "/b/odom", "/a/formation_error"]
    for topic in slow:
        assert fast[topic].shape == slow[topic].shape == (N, 6 if "odom" in topic else 4)
        np.testing.assert_array_equal(fast[topic], slow[topic], err_msg=topic)


def test_only_topics_of_one_layout_are_read_as_columns(bag: Path) -> None:
    from bringup_scripts.bags.reader import read_raw

    datas: dict[str, list[bytes]] = {}
    for m in read_raw(bag):
        datas.setdefault(m.topic, []).append(m.data)
    assert cdr.odometry_columns(datas["/a/odom"]) is not None
    assert cdr.vector3_stamped_columns(datas["/a/formation_error"]) is not None
    assert cdr.odometry_columns(datas["/b/odom"]) is None  # frame ids differ
    assert cdr.odometry_columns(datas["/a/odom"][:5] + [datas["/a/odom"][5][:-8]]) is None
    assert cdr.odometry_columns([b"\x00\x01"]) is None  # too short to be an odometry
