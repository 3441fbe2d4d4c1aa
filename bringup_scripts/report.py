"""``swarm report``: metrics of a run computed from its bag alone (SPEC 6).

The bag is self-describing through its topics: the leader is the robot with a ``reference``
topic; true slip comes from ``slip_true``; estimates from ``slip_estimate``.
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from bringup_scripts.bag import read_messages
from formation_core import metrics
from formation_core.angles import yaw_from_quaternion
from swarm_ros import topics

SLIP_BAND = 0.02  # settling band of the slip estimate, relative to the true slip
LATE_START_S = 10.0


class ReportError(RuntimeError):
    """A bag that lacks what a metric needs; one line."""


def _stamp_s(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def load_series(bag_dir: Path) -> dict[str, np.ndarray]:
    """Every Odometry topic as rows (t, x, y, theta, v, omega); Vector3Stamped as (t, x, y, z)."""
    rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
    for m in read_messages(bag_dir):
        msg = m.message
        if m.msgtype == topics.ODOM_TYPE:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            rows[m.topic].append((_stamp_s(msg.header), p.x, p.y,
                                  yaw_from_quaternion(q.z, q.w, q.x, q.y),
                                  msg.twist.twist.linear.x, msg.twist.twist.angular.z))
        elif m.msgtype == topics.VECTOR_TYPE:
            v = msg.vector
            rows[m.topic].append((_stamp_s(msg.header), v.x, v.y, v.z))
    out = {}
    for topic, values in rows.items():
        arr = np.array(values)
        out[topic] = arr[np.argsort(arr[:, 0], kind="stable")]
    return out


def robots_in(series: dict[str, np.ndarray]) -> list[str]:
    suffix = "/" + topics.ODOM
    return sorted(t[1:-len(suffix)] for t in series if t.endswith(suffix))


def compute(bag_dir: Path | str) -> dict[str, Any]:
    """All metrics of a bag as a JSON-ready dict."""
    bag_dir = Path(bag_dir)
    series = load_series(bag_dir)
    robots = robots_in(series)
    if not robots:
        raise ReportError(f"{bag_dir}: no /<robot>/odom topic in the bag")
    result: dict[str, Any] = {"bag": str(bag_dir), "robots": robots}
    leaders = [r for r in robots if topics.qualified(r, topics.REFERENCE) in series]
    result["duration_s"] = float(max(s[-1, 0] for s in series.values()))
    result["slip_estimate"] = {}
    result["slip_true"] = {}
    result["slip_settling_time_s"] = {}
    for robot in robots:
        est = series.get(topics.qualified(robot, topics.SLIP_ESTIMATE))
        true = series.get(topics.qualified(robot, topics.SLIP_TRUE))
        if true is not None:
            result["slip_true"][robot] = {"left": float(true[-1, 1]), "right": float(true[-1, 2])}
        if est is None:
            continue
        result["slip_estimate"][robot] = {"left": float(est[-1, 1]), "right": float(est[-1, 2])}
        if true is not None:
            truth = metrics.resample(est[:, 0], true[:, 0], true[:, 1:3])
            rel = np.max(np.abs(est[:, 1:3] / truth - 1.0), axis=1)
            result["slip_settling_time_s"][robot] = metrics.settling_time(est[:, 0], rel, SLIP_BAND)
    if leaders:
        leader = leaders[0]
        odom = series[topics.qualified(leader, topics.ODOM)]
        ref = series[topics.qualified(leader, topics.REFERENCE)]
        t = odom[:, 0]
        inside = (t >= ref[0, 0]) & (t <= ref[-1, 0])
        ref_xy = metrics.resample(t[inside], ref[:, 0], ref[:, 1:3])
        err = metrics.position_error(odom[inside, 1:3], ref_xy)
        late = t[inside] >= LATE_START_S
        result["leader"] = leader
        result["leader_rmse_m"] = metrics.rmse(err)
        result["leader_rmse_after_10s_m"] = metrics.rmse(err[late]) if late.any() else None
        result["leader_max_error_m"] = float(np.max(err))
        result["leader_final_error_m"] = float(err[-1])
    return result


def format_text(result: dict[str, Any]) -> str:
    lines = [f"bag: {result['bag']}  ({result['duration_s']:.1f} s simulated)"]
    if "leader" in result:
        lines.append(
            f"leader {result['leader']}: tracking RMSE {result['leader_rmse_m']:.4f} m"
            + (f", after 10 s {result['leader_rmse_after_10s_m']:.4f} m"
               if result.get("leader_rmse_after_10s_m") is not None else "")
            + f", max {result['leader_max_error_m']:.3f} m"
        )
    for robot, est in result["slip_estimate"].items():
        true = result["slip_true"].get(robot)
        settle = result["slip_settling_time_s"].get(robot)
        lines.append(
            f"slip {robot}: estimate left {est['left']:.3f} right {est['right']:.3f}"
            + (f" (true {true['left']:.3f} / {true['right']:.3f})" if true else "")
            + (f", within {SLIP_BAND:.0%} from t = {settle:.1f} s" if settle is not None
               else ", not settled within 2%")
        )
    return "\n".join(lines)


def to_json(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=2, sort_keys=True)
