"""TF as a ROS 2 robot publishes it, in every bag; and the Foxglove layout of each topology.

Each simulated robot publishes on ``/tf``, with every odometry, ``<robot>/odom ->
<robot>/base_link`` from its wheel odometry (diff_drive_controller's transform) and ``world ->
<robot>/odom`` from its pose source, so that ``world -> <robot>/base_link`` through the two is the
``odom`` pose (REP 105: a frame has one parent, the localization moves the odom frame).
:func:`assert_tf_and_estimates` judges a recorded bag; here it judges the golden triangle bag (a
lockstep run recorded by ``swarm golden --refresh``), and tests/test_lockstep.py runs it on that
module's fresh lockstep run.
"""
from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import pytest
import yaml

from conftest import write_map_bag

from bringup_scripts.bags.reader import bag_topics, read_raw
from bringup_scripts.bringup import topology_file
from bringup_scripts.report import foxglove, golden
from formation_core.angles import wrap_angle
from swarm_ros import cdr, convert, topics

REPO = Path(__file__).resolve().parents[1]
GOLDEN_TRIANGLE = golden.GOLDEN_DIR / "triangle"


def _compose(parent: cdr.Transform, child: cdr.Transform) -> tuple[float, float, float]:
    """(x, y, yaw) of ``child``'s frame in ``parent``'s parent (planar transforms)."""
    yaw_p = cdr.quaternion_yaw(parent.qx, parent.qy, parent.qz, parent.qw)
    yaw_c = cdr.quaternion_yaw(child.qx, child.qy, child.qz, child.qw)
    c, s = math.cos(yaw_p), math.sin(yaw_p)
    return (parent.x + c * child.x - s * child.y, parent.y + s * child.x + c * child.y,
            wrap_angle(yaw_p + yaw_c))


def assert_tf_and_estimates(bag: Path, world: str = "world") -> None:
    """``bag`` has, at every odometry tick of every simulated robot, one /tf message holding both
    of its transforms (stamped with the tick: world -> odom composed with odom -> base_link is
    the odom pose, odom -> base_link is the wheel odometry), and a LeaderEstimate on every
    follower's leader_estimate at every tick."""
    types = bag_topics(bag)
    assert types[topics.TF] == topics.TF_TYPE
    robots = sorted(t.split("/")[1] for t in types if t.endswith("/" + topics.WHEEL_ODOM))
    followers = sorted(t.split("/")[1] for t in types if t.endswith("/" + topics.LEADER_ESTIMATE))
    assert robots and followers
    for f in followers:
        assert types[topics.qualified(f, topics.LEADER_ESTIMATE)] == topics.ESTIMATE_TYPE
    wanted = {topics.TF, *(topics.qualified(r, n) for r in robots for n in (topics.ODOM, topics.WHEEL_ODOM)),
              *(topics.qualified(f, topics.LEADER_ESTIMATE) for f in followers)}
    by_topic: dict[str, list[bytes]] = defaultdict(list)
    for m in read_raw(bag, wanted):
        by_topic[m.topic].append(m.data)
    tf: dict[tuple[str, str], dict[int, cdr.Transform]] = defaultdict(dict)
    for data in by_topic[topics.TF]:
        transforms = cdr.decode_tf(data)
        assert len(transforms) == 2  # one message per robot and tick, both transforms
        assert len({t.child.split("/")[0] for t in transforms} | {transforms[1].parent.split("/")[0]}) == 1
        for t in transforms:
            assert t.stamp_ns not in tf[(t.parent, t.child)], f"two {t.parent} -> {t.child} at {t.stamp_ns}"
            tf[(t.parent, t.child)][t.stamp_ns] = t
    for r in robots:
        odom = [cdr.decode_odometry(d) for d in by_topic[topics.qualified(r, topics.ODOM)]]
        wheel = {o.stamp_ns: o for o in map(cdr.decode_odometry,
                                            by_topic[topics.qualified(r, topics.WHEEL_ODOM)])}
        placed, moved = tf[(world, f"{r}/odom")], tf[(f"{r}/odom", f"{r}/base_link")]
        ticks = [o.stamp_ns for o in odom]
        assert len(ticks) > 10 and sorted(placed) == sorted(moved) == sorted(wheel) == ticks, r
        for o in odom:
            x, y, yaw = _compose(placed[o.stamp_ns], moved[o.stamp_ns])
            assert (x, y) == pytest.approx((o.x, o.y), abs=1e-9), (r, o.stamp_ns)
            assert abs(wrap_angle(yaw - o.theta)) < 1e-9
            w, m = wheel[o.stamp_ns], moved[o.stamp_ns]
            assert (m.x, m.y, m.qz, m.qw) == (w.x, w.y, w.qz, w.qw)  # the wheel odometry, bit for bit
    ticks = len(by_topic[topics.qualified(robots[0], topics.ODOM)])
    for f in followers:
        estimates = [cdr.decode_estimate(d) for d in by_topic[topics.qualified(f, topics.LEADER_ESTIMATE)]]
        assert len(estimates) == ticks, f
        assert [e.stamp_ns for e in estimates] == sorted({e.stamp_ns for e in estimates})
        assert estimates[-1].valid  # the observer knows the leader by the end


def test_golden_triangle_bag_has_both_transforms_per_robot_and_estimates_at_every_tick() -> None:
    assert_tf_and_estimates(GOLDEN_TRIANGLE)


def test_odom_frame_in_world_composes_back_to_the_pose() -> None:
    for pose, wheel in [((1.0, 2.0, 0.5), (0.3, -0.2, 1.0)), ((0, 0, 0), (0, 0, 0)),
                        ((-3.0, 0.5, -2.9), (4.0, 1.0, 3.1))]:
        placed, moved = cdr.decode_tf(convert.tf_cdr(7, "world", "r", pose, wheel))
        assert (placed.parent, placed.child, moved.parent, moved.child) == (
            "world", "r/odom", "r/odom", "r/base_link")
        x, y, yaw = _compose(placed, moved)
        assert (x, y) == pytest.approx(pose[:2], abs=1e-12)
        assert abs(wrap_angle(yaw - pose[2])) < 1e-12


# ------------------------------------------------------------------------- the Foxglove layout


def _panels(layout: dict) -> list[str]:
    def leaves(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert isinstance(node, dict) and node["direction"] in ("row", "column")
        assert 0 < node.get("splitPercentage", 50) < 100
        return leaves(node["first"]) + leaves(node["second"])

    return leaves(layout["layout"])


@pytest.mark.parametrize("name", ["leader.yaml", "triangle.yaml", "pentagon.yaml", "wedge8.yaml",
                                  "crossing.yaml"])
def test_layout_names_every_robot_of_the_topology(name: str) -> None:
    topology = topology_file.load(name)
    layout = foxglove.layout(topology)
    configs = layout["configById"]
    panels = _panels(layout)
    assert sorted(panels) == sorted(configs)
    three_d = configs[next(p for p in panels if p.startswith("3D!"))]
    assert three_d["followTf"] == "world"
    text = json.dumps(layout)
    recorded = foxglove.layout_topics(topology)
    for robot in topology.robots:
        assert three_d["transforms"][f"frame:{robot.name}/base_link"]["visible"] is True
        assert f"/{robot.name}/slip_estimate.vector.x" in text, robot.name
    plotted = {p["value"].split(".", 1)[0] for c in configs.values() for p in c.get("paths", [])}
    assert plotted <= recorded  # nothing a run of the topology does not publish
    followers = [r.name for r in topology.robots if r.role.value == "follower"]
    for f in followers:
        assert f"/{f}/formation_error.vector.x" in text and f"/{f}/leader_estimate.x" in text


def test_docs_layout_is_the_generated_one_of_the_demo() -> None:
    """docs/foxglove_layout.json is the triangle's (``make demo``), as the generator writes it."""
    stored = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    assert stored == foxglove.layout(topology_file.load("triangle.yaml")), (
        "regenerate: python -m bringup_scripts.report.foxglove triangle.yaml > docs/foxglove_layout.json")


def test_report_writes_the_layout_of_a_bag(tmp_path: Path) -> None:
    from bringup_scripts import cli

    out = tmp_path / "layout.json"
    assert cli.main(["report", str(GOLDEN_TRIANGLE), "--foxglove-layout", str(out)]) == 0
    written = json.loads(out.read_text())
    copy = yaml.safe_load((GOLDEN_TRIANGLE / "swarm_topology.yaml").read_text())
    assert written == foxglove.layout(topology_file.load(GOLDEN_TRIANGLE / "swarm_topology.yaml"))
    for robot in copy["robots"]:
        assert f"frame:{robot['name']}/base_link" in json.dumps(written)
    # a bag without its topology copy: the robots from its topics
    assert foxglove.layout_of_bag(GOLDEN_TRIANGLE) == written
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in GOLDEN_TRIANGLE.iterdir():
        if f.name != "swarm_topology.yaml":
            (bare / f.name).symlink_to(f)
    robots = {k.split(":", 1)[1] for c in foxglove.layout_of_bag(bare)["configById"].values()
              for k in c.get("transforms", {})}
    assert robots >= {f"{r['name']}/base_link" for r in copy["robots"]}


def test_the_layout_of_a_bag_with_slip_maps_shows_the_leader_s_map(tmp_path: Path) -> None:
    """With maps (a topology copy with ``slip_map``, or only the topics), the leader's
    ``/leader/slip_map`` in a Raw Messages panel and its cells' slips in a Plot; without, neither."""
    with_copy = write_map_bag(tmp_path / "map")
    bare = write_map_bag(tmp_path / "bare", topology_copy=False)
    topology = topology_file.load(with_copy / "swarm_topology.yaml")
    assert topology.slip_map is not None
    for bag in (with_copy, bare):
        layout = foxglove.layout_of_bag(bag)
        configs = layout["configById"]
        assert sorted(_panels(layout)) == sorted(configs)
        raws = {c["topicPath"] for p, c in configs.items() if p.startswith("RawMessages!")}
        assert "/leader/slip_map" in raws
        plot = configs["Plot!slip_map"]
        assert plot["xAxisVal"] == "index"
        assert [p["value"] for p in plot["paths"]] == ["/leader/slip_map.cells[:].slip_left",
                                                      "/leader/slip_map.cells[:].slip_right"]
        plotted = {p["value"].split(".", 1)[0] for c in configs.values() for p in c.get("paths", [])}
        assert plotted | raws <= foxglove.layout_topics(topology)
        json.loads(foxglove.dump(layout))
    assert foxglove.layout_of_bag(with_copy) == foxglove.layout(topology)
    assert "slip_map" not in json.dumps(foxglove.layout_of_bag(GOLDEN_TRIANGLE))
