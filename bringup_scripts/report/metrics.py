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

from bringup_scripts.bags.reader import RawMessage, bag_topics, read_messages, read_raw
from bringup_scripts.report.raised import describe, raised
from formation_core import metrics
from formation_core.angles import yaw_from_quaternion
from swarm_ros import cdr, topics
from swarm_ros.diagnostics import ROBOT_STATUS

SLIP_BAND = 0.02  # settling band of the slip estimate, relative to the true slip
LATE_START_S = 10.0  # "after 10 s" metrics
OBSERVER_START_S = 2.0  # observer errors are judged after this
FORMATION_BAND_M = 0.05  # settling band of formation errors
OBSERVER_BAND = 0.03  # settling band of observer errors (m, m/s, rad/s)
# a bag without /clock whose stamps start past this is on system time (swarm run --system-time):
# its times are reported from its first message (no simulation is stamped three years in)
SYSTEM_TIME_FROM_S = 1e8


class ReportError(RuntimeError):
    """A bag that lacks what a metric needs; one line."""


def _stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _columns(msgtype: str, datas: list[bytes]) -> np.ndarray | None:
    """A whole topic's rows at once (one layout), or None: decode it message by message."""
    if msgtype == topics.ODOM_TYPE:
        c = cdr.odometry_columns(datas)
        if c is None:
            return None
        t, x, y, qx, qy, qz, qw, v, omega = c.T
        # yaw_from_quaternion's operations on every row (so the same bits as one by one)
        theta = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return np.column_stack([t, x, y, theta, v, omega])
    if msgtype == topics.VECTOR_TYPE:
        return cdr.vector3_stamped_columns(datas)
    if msgtype == topics.ESTIMATE_TYPE:  # the rows of valid estimates, without the flag
        c = cdr.leader_estimate_columns(datas)
        return c[c[:, 1] == 1.0][:, [0, *range(2, 12)]] if c is not None and c[:, 1].any() else None
    return None


def _decode_into(rows: dict[str, list[tuple[float, ...]]], m: RawMessage) -> None:
    """One message's row (odometry, vector or leader estimate) appended to its topic's."""
    try:
        if m.msgtype in (topics.ESTIMATE_TYPE, topics.JOINT_STATE_ESTIMATE_TYPE):
            e = (cdr.decode_estimate(m.data) if m.msgtype == topics.ESTIMATE_TYPE  # older bags: JointState
                 else cdr.estimate_of_joint_state(cdr.decode_joint_state(m.data)))
            if e is not None and e.valid:
                rows[m.topic].append((_stamp_s(e), *e[4:]))
        elif m.msgtype == topics.ODOM_TYPE:
            o = cdr.decode_odometry(m.data)
            rows[m.topic].append((_stamp_s(o), o.x, o.y,
                                  yaw_from_quaternion(o.qz, o.qw, o.qx, o.qy), o.v, o.omega))
        elif m.msgtype == topics.VECTOR_TYPE:
            v = cdr.decode_vector3_stamped(m.data)
            rows[m.topic].append((_stamp_s(v), v.x, v.y, v.z))
    except cdr.CdrError as exc:
        raise ReportError(f"{m.topic}: a malformed message at log time "
                          f"{m.log_time_ns / 1e9:.3f} s: {exc}") from None


def load_series(bag_dir: Path) -> dict[str, np.ndarray]:
    """Per topic, rows sorted by stamp: Odometry (t, x, y, theta, v, omega); Vector3Stamped
    (t, x, y, z); leader estimates (t, x, y, theta, v, omega, x', y', theta', v', omega')."""
    rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
    tables: dict[str, np.ndarray] = {}
    # raw CDR through swarm_ros.cdr: the same numbers as the typed path, 10-20x faster; a topic
    # of odometry or vectors whose messages share one layout is read as a whole (numpy columns)
    by_topic: dict[str, tuple[str, list[RawMessage]]] = {}
    for m in read_raw(bag_dir):
        by_topic.setdefault(m.topic, (m.msgtype, []))[1].append(m)
    for topic, (msgtype, messages) in by_topic.items():
        columns = _columns(msgtype, [m.data for m in messages])
        if columns is not None:
            tables[topic] = columns
            continue
        for m in messages:
            _decode_into(rows, m)
    out = {}
    for topic in by_topic:  # in the order the topics first appear, as before
        arr = tables[topic] if topic in tables else np.array(rows[topic]) if topic in rows else None
        if arr is not None:
            out[topic] = arr[np.argsort(arr[:, 0], kind="stable")]
    for default, actual in remapped_topics(bag_dir).items():
        if actual in out and default not in out:
            out[default] = out.pop(actual)
    # a sim with noisy or late sensing also recorded the truth: metrics judge the truth, and
    # what the controllers saw stays available as <robot>/odom_measured
    for topic in [t for t in out if t.endswith("/" + topics.GROUND_TRUTH)]:
        robot_odom = topic[:-len(topics.GROUND_TRUTH)] + topics.ODOM
        if robot_odom in out:
            out[robot_odom[:-len(topics.ODOM)] + "odom_measured"] = out[robot_odom]
        out[robot_odom] = out.pop(topic)
    return out


def remapped_topics(bag_dir: Path) -> dict[str, str]:
    """``/<robot>/odom`` (and ``cmd_vel``) -> the topic it was remapped to in the run, from the
    topology copy ``swarm run`` keeps in the bag (none: every topic has its default name)."""
    from bringup_scripts.bringup import topology_file
    from bringup_scripts.bringup.options import TOPOLOGY_COPY
    from formation_core.topology import TopologyError

    copy = Path(bag_dir) / TOPOLOGY_COPY
    if not copy.is_file():
        return {}
    try:
        topology = topology_file.load(copy)
    except TopologyError:
        return {}
    return {f"/{r.name}/{key}": target for r in topology.robots for key, target in r.remaps}


def system_time_origin(series: dict[str, np.ndarray], has_clock: bool) -> float | None:
    """The first message's stamp [s] of a bag on system time (no /clock, stamps past
    SYSTEM_TIME_FROM_S); None for a bag on simulated time."""
    if has_clock or not series:
        return None
    first = min(float(s[0, 0]) for s in series.values() if len(s))
    return first if first > SYSTEM_TIME_FROM_S else None


def absent_robots(bag_dir: Path, series: dict[str, np.ndarray]) -> dict[str, str]:
    """The robots of the run's topology (its copy in the bag) that took no part: robot -> why,
    so that none is silently missing from the report."""
    from bringup_scripts.bringup import topology_file
    from bringup_scripts.bringup.options import TOPOLOGY_COPY
    from formation_core.topology import Driver, TopologyError

    copy = Path(bag_dir) / TOPOLOGY_COPY
    try:
        topology = topology_file.load(copy) if copy.is_file() else None
    except TopologyError:
        topology = None
    out = {}
    for r in topology.robots if topology is not None else ():
        driven = r.driver is Driver.EXTERNAL
        if topics.qualified(r.name, topics.ODOM) not in series:
            out[r.name] = ("no odometry in the bag" + (f" (its driver never published "
                                                        f"{r.topic(topics.ODOM)})" if driven else ""))
        elif topics.qualified(r.name, topics.SLIP_ESTIMATE) not in series:
            out[r.name] = ("its controllers never answered its odometry (no slip_estimate in "
                           "the bag; the run's warnings say why)")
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
    origin = system_time_origin(series, topics.CLOCK in bag_topics(bag_dir))
    if origin is not None:  # (keys of a bag on system time only: sim bags' metrics unchanged)
        result["clock"] = "system"
        result["started_at_s"] = origin  # the first message's stamp [s]
        for s in series.values():
            s[:, 0] -= origin
    result["degraded"] = degradations(bag_dir)
    result["warnings"] = raised(bag_dir)  # every warning and error, degradations included
    if origin is not None:
        for entry in result["degraded"] + result["warnings"]:
            for key in ("t_s", "until_s"):
                if entry.get(key, 0.0) > SYSTEM_TIME_FROM_S:
                    entry[key] -= origin
    result["lockstep_give_ups"] = [
        {"topic": d["topic"], "t_s": d["t_s"]} for d in result["degraded"]
        if d["name"] == topics.LOCKSTEP_STATUS and "topic" in d]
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
    result["slip_uncertainty"], result["pose_noise"] = _identifier(series, robots)
    refused = refused_inputs(series, robots)
    if refused:  # robot -> its counts (the key only when something was refused)
        result["refused_inputs"] = refused
    absent = absent_robots(bag_dir, series)
    if absent:  # robot -> why it took no part (the key only when one did not)
        result["absent"] = absent
    leader: str | None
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
    leader = leaders[0] if leaders else _leader_without_reference(series, robots)
    followers = [r for r in robots if topics.qualified(r, topics.LEADER_ESTIMATE) in series]
    if leader is not None and followers:
        result.update(_formation_metrics(series, leader, followers))
    return result


def degradations(bag_dir: Path | str) -> list[dict[str, Any]]:
    """What degraded during the run, from the WARN and ERROR statuses the supervisor wrote on
    /diagnostics (not the robots' live health, which :func:`raised` lists): each
    ``{"name", "robot", "message", "t_s", ...its key-values}``, in the order they came."""
    if topics.DIAGNOSTICS not in bag_topics(bag_dir):  # cheaper than a typestore for nothing
        return []
    out = []
    for m in read_messages(bag_dir, [topics.DIAGNOSTICS]):
        for status in m.message.status:
            if status.level < 1 or status.name.startswith(ROBOT_STATUS):
                continue  # OK (the typestore reads a ROS byte as an int), or a robot's health
            entry: dict[str, Any] = {"name": status.name, "robot": status.hardware_id,
                                     "message": status.message,
                                     "t_s": _stamp_s(m.message.header.stamp)}
            for kv in status.values:
                entry[kv.key] = float(kv.value) if kv.key == "t_s" else kv.value
            out.append(entry)
    return out


def _leader_without_reference(series: dict[str, np.ndarray], robots: list[str]) -> str | None:
    """A bag without a reference topic: the one robot that estimates no leader (or None)."""
    candidates = [r for r in robots if topics.qualified(r, topics.LEADER_ESTIMATE) not in series]
    return candidates[0] if len(candidates) == 1 else None


def _formation_metrics(series: dict[str, np.ndarray], leader: str, followers: list[str]) -> dict:
    """SPEC 6: e_i(t) = p_0(t) + Delta_i(t) - p_i(t); E(t) against R_r; observer errors."""
    lodom = series[topics.qualified(leader, topics.ODOM)]
    ref = series.get(topics.qualified(leader, topics.REFERENCE))
    out: dict[str, Any] = {"followers": followers, "follower_rmse_m": {},
                           "follower_rmse_after_10s_m": {}, "formation_settling_time_s": {},
                           "observer_error": {}}
    pooled, pooled_late, total_terms = [], [], []
    for f in followers:
        odom = series[topics.qualified(f, topics.ODOM)]
        t = odom[:, 0]
        t = t[(t >= lodom[0, 0]) & (t <= lodom[-1, 0])]
        own = metrics.resample(t, odom[:, 0], odom[:, 1:4], angle_columns=(2,))
        lead = metrics.resample(t, lodom[:, 0], lodom[:, 1:3])
        offsets = series.get(topics.qualified(f, topics.FORMATION_OFFSET))
        if offsets is None:
            continue
        off = metrics.resample(t, offsets[:, 0], offsets[:, 1:3])  # held before the first one
        err = metrics.position_error(lead + off, own[:, :2])
        late = t >= LATE_START_S
        pooled.append(err)
        pooled_late.append(err[late])
        out["follower_rmse_m"][f] = metrics.rmse(err)
        out["follower_rmse_after_10s_m"][f] = metrics.rmse(err[late]) if late.any() else None
        out["formation_settling_time_s"][f] = metrics.settling_time(t, err, FORMATION_BAND_M)
        if ref is not None:
            r = metrics.resample(t, ref[:, 0], ref[:, 1:4], angle_columns=(2,))
            d = own - np.column_stack([r[:, :2] + off, r[:, 2]])
            d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
            total_terms.append((t, np.sqrt(np.sum(d * d, axis=1))))
        out["observer_error"][f] = _observer_error(series, f, lodom)
    if pooled:
        everything = np.concatenate(pooled)
        late_all = np.concatenate(pooled_late)
        out["formation_rmse_m"] = metrics.rmse(everything)
        out["formation_rmse_after_10s_m"] = metrics.rmse(late_all) if late_all.size else None
    if total_terms:
        n = min(len(tt) for tt, _ in total_terms)
        t_common = total_terms[0][0][:n]
        total = np.sum([e[:n] for _, e in total_terms], axis=0)
        out["total_formation_error"] = {
            "mean": float(np.mean(total)), "max": float(np.max(total)),
            "final": float(total[-1]),
            "settling_time_s": metrics.settling_time(t_common, total, FORMATION_BAND_M * len(
                total_terms)),
        }
    return out


def _observer_error(series: dict[str, np.ndarray], follower: str, lodom: np.ndarray) -> dict:
    est = series[topics.qualified(follower, topics.LEADER_ESTIMATE)]
    t = est[:, 0]
    inside = (t >= lodom[0, 0]) & (t <= lodom[-1, 0])
    t = t[inside]
    truth = metrics.resample(t, lodom[:, 0], lodom[:, 1:6], angle_columns=(2,))
    e = est[inside, 1:6] - truth
    position = np.hypot(e[:, 0], e[:, 1])
    heading = np.abs(np.angle(np.exp(1j * e[:, 2])))
    late = t >= OBSERVER_START_S
    out: dict[str, Any] = {}
    for name, values in (("position_m", position), ("heading_rad", heading),
                         ("v_m_s", np.abs(e[:, 3])), ("omega_rad_s", np.abs(e[:, 4]))):
        out[f"{name}_rms_after_2s"] = metrics.rmse(values[late]) if late.any() else None
        out[f"{name}_max_after_2s"] = float(np.max(values[late])) if late.any() else None
        out[f"{name}_settling_time_s"] = metrics.settling_time(t, values, OBSERVER_BAND)
    return out


def format_text(result: dict[str, Any]) -> str:
    if result.get("clock") == "system":
        import datetime as dt

        began = dt.datetime.fromtimestamp(result["started_at_s"], dt.timezone.utc)
        lines = [f"bag: {result['bag']}  ({result['duration_s']:.1f} s on system time, times "
                 f"from its first message at {began:%Y-%m-%d %H:%M:%S} UTC)"]
    else:
        lines = [f"bag: {result['bag']}  ({result['duration_s']:.1f} s simulated)"]
    if "leader" in result:
        lines.append(
            f"leader {result['leader']}: tracking RMSE {result['leader_rmse_m']:.4f} m"
            + (f", after 10 s {result['leader_rmse_after_10s_m']:.4f} m"
               if result.get("leader_rmse_after_10s_m") is not None else "")
            + f", max {result['leader_max_error_m']:.3f} m"
        )
    if "formation_rmse_m" in result:
        late = result.get("formation_rmse_after_10s_m")
        lines.append(f"formation: pooled RMSE {result['formation_rmse_m']:.4f} m"
                     + (f", after 10 s {late:.4f} m" if late is not None else ""))
        for f in result["followers"]:
            if f not in result["follower_rmse_m"]:
                continue
            obs = result["observer_error"][f]
            settle = result["formation_settling_time_s"][f]
            lines.append(
                f"  {f}: RMSE {result['follower_rmse_m'][f]:.4f} m"
                + (f", within {FORMATION_BAND_M * 100:.0f} cm from t = {settle:.1f} s"
                   if settle is not None else ", never within 5 cm")
                + (f"; observer RMS after 2 s: {obs['position_m_rms_after_2s']:.4f} m,"
                   f" {obs['v_m_s_rms_after_2s']:.4f} m/s, {obs['omega_rad_s_rms_after_2s']:.4f} rad/s"
                   if obs["position_m_rms_after_2s"] is not None else "")
            )
        if "total_formation_error" in result:
            tfe = result["total_formation_error"]
            lines.append(f"  E(t): mean {tfe['mean']:.3f}, max {tfe['max']:.3f}, "
                         f"final {tfe['final']:.3f}")
    for robot, why in result.get("absent", {}).items():
        lines.append(f"robot {robot} took no part: {why}")
    for robot, est in result["slip_estimate"].items():
        true = result["slip_true"].get(robot)
        settle = result["slip_settling_time_s"].get(robot)
        lines.append(
            f"slip {robot}: estimate left {est['left']:.3f} right {est['right']:.3f}"
            + (f" (true {true['left']:.3f} / {true['right']:.3f})" if true else "")
            + (f", within {SLIP_BAND:.0%} from t = {settle:.1f} s" if settle is not None
               else ", not settled within 2%" if true else
               "; no true slip was recorded (an external driver's robot): nothing to judge "
               "the estimate against")
        )
    for robot, sigma in result.get("slip_uncertainty", {}).items():
        noise = result.get("pose_noise", {}).get(robot)
        lines.append(
            f"identifier {robot}: 1-sigma left {sigma['left']:.4f} right {sigma['right']:.4f}, "
            f"gain share {sigma['share']:.2f}"
            + (f"; pose source noise {1000 * noise['position_m']:.2f} mm / "
               f"{1000 * noise['heading_rad']:.2f} mrad ({noise['source']})" if noise else ""))
    for robot, counts in result.get("refused_inputs", {}).items():
        lines.append(f"refused inputs {robot}: " + ", ".join(
            f"{n} {key.replace('_', ' ')}" for key, n in sorted(counts.items()) if n))
    for d in result.get("degraded", []):
        lines.append(f"degraded at t = {d['t_s']:.2f} s: {d['message'].removeprefix('swarm: ')}")
    degraded = {d["message"] for d in result.get("degraded", [])}  # said just above
    lines += [describe(w) for w in result.get("warnings", []) if w["message"] not in degraded]
    return "\n".join(lines)


def _identifier(series: dict[str, np.ndarray], robots: list[str]
                ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, Any]]]:
    """Each identifying robot's last slip 1-sigma and gain share (``slip_uncertainty``), and its
    pose source's last noise estimate (``pose_noise``)."""
    sigma: dict[str, dict[str, float]] = {}
    noise: dict[str, dict[str, Any]] = {}
    for robot in robots:
        u = series.get(topics.qualified(robot, topics.SLIP_UNCERTAINTY))
        if u is not None and len(u):
            sigma[robot] = {"left": float(u[-1, 1]), "right": float(u[-1, 2]),
                            "share": float(u[-1, 3])}
        n = series.get(topics.qualified(robot, topics.POSE_NOISE))
        if n is not None and len(n):
            noise[robot] = {"position_m": float(n[-1, 1]), "heading_rad": float(n[-1, 2]),
                            "source": "declared" if n[-1, 3] > 0.5 else "estimated"}
    return sigma, noise


def refused_inputs(series: dict[str, np.ndarray], robots: list[str]) -> dict[str, dict[str, int]]:
    """Per robot, the inputs refused as implausible over the run (issue 26): odometries its
    controller refused, neighbours' estimates its observer refused or gated (the last counts of
    ``refused_odometry`` and ``refused_estimates``), neighbours' slip maps its controller refused
    (``refused_maps``); robots with none are left out."""
    out: dict[str, dict[str, int]] = {}
    for robot in robots:
        counts = {}
        odom = series.get(topics.qualified(robot, topics.REFUSED_ODOMETRY))
        if odom is not None and len(odom):
            counts["refused_odometry"] = int(odom[:, 1].max())
        est = series.get(topics.qualified(robot, topics.REFUSED_ESTIMATES))
        if est is not None and len(est):
            counts["refused_estimates"] = int(est[:, 1].max())
            counts["gated_estimates"] = int(est[:, 2].max())
        maps = series.get(topics.qualified(robot, topics.REFUSED_MAPS))
        if maps is not None and len(maps):
            counts["refused_maps"] = int(maps[:, 1].max())
        if any(counts.values()):
            out[robot] = counts
    return out


def to_json(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=2, sort_keys=True)
