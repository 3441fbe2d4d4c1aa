"""The whole swarm in numpy, tick by tick, with exactly the timing of the ROS graph.

This is the reference model of the nodes (tests compare the graph's bags against it) and the
starting point of batch studies. One tick of period h at t_k = k h, as in the graph:

1. every plant has integrated [t_{k-1}, t_k] under its held command and reports odometry at t_k
   (pose, and the twist of that last interval); the reference robot is at t_k;
2. every observer steps to t_k from what it heard stamped t_{k-1} (neighbours' estimates, the
   leader's odometry if pinned; the leader's acceleration is the difference of its last two);
   an observer that has heard nothing yet waits, and starts from the mean of what it hears;
3. every controller answers odometry(t_k) with a command held over [t_k, t_{k+1}], evaluated half
   a period ahead when ZOH compensation is on (not on its first step, whose period it cannot
   know yet), and from its second step on updates its slip estimate with the period that ended.

Each robot's step is the nodes' own (:mod:`formation_core.steps`); this module only orders them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from formation_core.adaptation import IdentifierGains, SlipEvidence
from formation_core.follower import FollowerGains, FollowerMode, OffsetFrame, formation_target
from formation_core.kinematics import (
    PlantState,
    SlipField,
    WheelGeometry,
    integrate_plant,
    plant_wheels,
)
from formation_core.leader import (
    LeaderGains,
    LeaderMode,
    believes_unit_slip,
    lateral_weight,
    lyapunov_v2,
)
from formation_core.observer import LeaderEstimate, ObserverGains, from_leader_state
from formation_core.profiles import VelocityProfile, integrate_reference
from formation_core.steps import ControllerStep, follower_step, leader_step, observe
from formation_core.topology import Role

FloatArray = NDArray[np.float64]


class ModelError(ValueError):
    """A swarm the numpy model cannot simulate (it refuses, rather than drop what it lacks)."""


@dataclass(frozen=True)
class RobotConfig:
    """One robot of the model; ``leader_*`` or ``follower_*``/``observer_*`` apply by role."""

    name: str
    role: Role
    initial_pose: tuple[float, float, float]
    geometry: WheelGeometry
    slip: SlipField
    zoh_compensation: bool = True
    initial_slip_estimate: float = 1.0
    leader_gains: LeaderGains | None = None
    leader_mode: LeaderMode = LeaderMode.ADAPTIVE
    follower_gains: FollowerGains | None = None
    follower_mode: FollowerMode = FollowerMode.ADAPTIVE
    adaptation_max_error_m: float = 0.0  # the follower's dead zone (0: none)
    identifier: IdentifierGains | None = None  # slip identification from motion (None: off)
    offset: tuple[float, float] = (0.0, 0.0)
    offset_frame: OffsetFrame = OffsetFrame.WORLD
    observer_gains: ObserverGains | None = None
    leader_weight: float = 1.0  # a_i0 of a pinned observer
    delay_aware: bool = True  # False: the printed observer (inputs held, no v/omega feedforward)


@dataclass(frozen=True)
class SwarmConfig:
    robots: tuple[RobotConfig, ...]
    edges: tuple[tuple[str, str], ...]  # (j, i): i hears j
    reference_profile: VelocityProfile | None
    reference_pose: tuple[float, float, float]
    rate_hz: float = 50.0
    plant_substep_s: float = 1e-3


@dataclass
class SwarmRun:
    """Sampled run: arrays indexed [tick, robot, ...] in ``names`` order (leader first)."""

    names: list[str]
    time_s: FloatArray
    pose: FloatArray  # (n, R, 3)
    twist: FloatArray  # (n, R, 2): v, omega of the interval that ended at t_k
    slip_estimate: FloatArray  # (n, R, 2)
    estimate: FloatArray  # (n, R, 5): x, y, theta, v, omega (NaN before an observer starts)
    offset_world: FloatArray  # (n, R, 2)
    reference_pose: FloatArray  # (n, 3)
    reference_velocity: FloatArray  # (n, 2)
    lyapunov_v2: FloatArray  # (n,) of the leader
    lyapunov_v1_rate: FloatArray  # (n,)
    extra: dict[str, Any] = field(default_factory=dict)


def simulate_swarm(config: SwarmConfig, duration_s: float) -> SwarmRun:
    """Run the model for ``duration_s``; see the module docstring for the timing."""
    h = 1.0 / config.rate_hz
    n = int(round(duration_s * config.rate_hz)) + 1
    robots = list(config.robots)
    leader_index = next(k for k, r in enumerate(robots) if r.role is Role.LEADER)
    robots.insert(0, robots.pop(leader_index))
    names = [r.name for r in robots]
    index = {name: k for k, name in enumerate(names)}
    count = len(robots)

    states = [PlantState(np.asarray(r.initial_pose, dtype=float), 0.0) for r in robots]
    mu_hat = np.array([[1.0, 1.0] if _unit_slip(r) else [r.initial_slip_estimate] * 2
                       for r in robots])
    wheels = np.zeros((count, 2))
    stepped = [False] * count  # whether each controller has answered an odometry before
    evidence: list[SlipEvidence | None] = [None] * count
    estimates: list[LeaderEstimate | None] = [None] * count
    heard_by = {k: [(1.0, index[j]) for j, i in config.edges if index[i] == k]
                for k in range(1, count)}
    ref_pose = np.asarray(config.reference_pose, dtype=float)
    prev_leader_twist: tuple[float, float] | None = None
    leader_odom_prev: LeaderEstimate | None = None

    out_pose = np.empty((n, count, 3))
    out_twist = np.empty((n, count, 2))
    out_mu = np.empty((n, count, 2))
    out_est = np.full((n, count, 5), np.nan)
    out_off = np.zeros((n, count, 2))
    out_ref = np.empty((n, 3))
    out_refvel = np.zeros((n, 2))
    out_v2 = np.full(n, np.nan)
    out_v1r = np.full(n, np.nan)

    for k in range(n):
        t = k * h
        if k > 0:
            for r_i, r in enumerate(robots):
                states[r_i] = integrate_plant(states[r_i], wheels[r_i], r.slip, r.geometry, t,
                                              config.plant_substep_s)
            if config.reference_profile is not None:
                ref_pose = integrate_reference(ref_pose, config.reference_profile, t - h, t)
        out_pose[k] = [s.pose for s in states]
        out_twist[k] = [(s.v, s.omega) for s in states]
        out_ref[k] = ref_pose

        # 2. observers step to t from what was stamped t - h
        leader_state_prev = leader_odom_prev
        new_estimates = list(estimates)
        for f in range(1, count):
            heard: list[tuple[float, LeaderEstimate]] = []
            for w, j in heard_by[f]:
                e_j = estimates[j]
                if j != 0 and e_j is not None and e_j.stamp_s <= t - 0.5 * h:
                    heard.append((w, e_j))
            if any(j == 0 for _, j in heard_by[f]) and leader_state_prev is not None:
                heard.append((robots[f].leader_weight, leader_state_prev))
            gains = robots[f].observer_gains
            assert gains is not None
            new_estimates[f] = observe(estimates[f], heard, gains, t, robots[f].delay_aware)
        estimates = new_estimates
        for f in range(1, count):
            e = estimates[f]
            if e is not None:
                out_est[k, f] = e.as_array()
        # the leader's odometry at t, as pinned observers will hear it next tick
        lv, lw = states[0].v, states[0].omega
        rates = ((0.0, 0.0) if prev_leader_twist is None else
                 ((lv - prev_leader_twist[0]) / h, (lw - prev_leader_twist[1]) / h))
        leader_odom_prev = from_leader_state(t, states[0].pose, lv, lw, *rates)
        prev_leader_twist = (lv, lw)

        # 3. controllers (each learns from the period that ended, then commands)
        for r_i, r in enumerate(robots):
            s = states[r_i]
            horizon = 0.5 * h if (r.zoh_compensation and stepped[r_i]) else 0.0
            dt = h if stepped[r_i] else 0.0  # the period that ended, from the second step on
            if r.role is Role.LEADER:
                step = _leader_step(r, s, ref_pose, config.reference_profile, t, h, horizon, dt,
                                    mu_hat[0], evidence[0], out_v2, out_v1r, out_refvel, k)
            else:
                est = estimates[r_i]
                if est is None:
                    wheels[r_i] = 0.0
                    continue
                target = formation_target(est, r.offset, r.offset_frame)
                out_off[k, r_i] = target.offset_world
                assert r.follower_gains is not None
                step = follower_step(
                    mu_hat[r_i], s.pose, s.v, s.omega, target.pose, target.v, target.omega,
                    gains=r.follower_gains, mode=r.follower_mode, geometry=r.geometry,
                    horizon_s=horizon, dt_s=dt, adapt=True,
                    max_error_m=r.adaptation_max_error_m, identify=r.identifier,
                    evidence=evidence[r_i])
            wheels[r_i] = plant_wheels(step.v_command, step.omega_command, r.geometry)
            mu_hat[r_i] = step.next_slip_estimate
            evidence[r_i] = step.evidence
            stepped[r_i] = True
        out_mu[k] = mu_hat  # the estimates the commands of tick k were compensated with
    return SwarmRun(names, cast(FloatArray, np.arange(n) * h), out_pose, out_twist, out_mu, out_est, out_off,
                    out_ref, out_refvel, out_v2, out_v1r)


def _unit_slip(r: RobotConfig) -> bool:
    """``fixed`` modes believe mu = 1 (the baseline); open loop keeps its initial estimate."""
    if r.role is Role.LEADER:
        return believes_unit_slip(r.leader_mode)
    return r.follower_mode is FollowerMode.FIXED


def _leader_step(r, s, ref_pose, profile, t, h, horizon, dt, mu_hat, evidence, out_v2, out_v1r,
                 out_refvel, k) -> ControllerStep:
    """The leader's step at tick k (and its Lyapunov bookkeeping)."""
    if profile is None:
        return ControllerStep(0.0, 0.0, np.zeros(3), mu_hat, mu_hat, None)
    v_r, w_r, _, _ = profile.evaluate(t)
    out_refvel[k] = (v_r, w_r)
    # as the node: v_r' is the backward difference of the last two reference samples
    v_r_dot = 0.0 if k == 0 else (v_r - out_refvel[k - 1, 0]) / h
    gains = r.leader_gains
    step = leader_step(mu_hat, s.pose, s.v, s.omega, ref_pose, v_r, w_r, v_r_dot, gains=gains,
                       mode=r.leader_mode, geometry=r.geometry, horizon_s=horizon, dt_s=dt,
                       adapt=True, identify=r.identifier, evidence=evidence)
    if step.law is not None:
        mu_true = r.slip.ratios(t, s.pose[0], s.pose[1])
        kappa = lateral_weight(v_r, v_r_dot, gains, r.leader_mode)[0]
        out_v2[k] = lyapunov_v2(step.error, kappa, mu_hat, mu_true, gains.adaptation_gain)
        out_v1r[k] = step.law.lyapunov_v1_rate
    return step
