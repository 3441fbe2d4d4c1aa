"""Closed-loop simulation of the laws in pure numpy, at the same sampled-data timing as the nodes.

The ROS graph is the product; this is its reference model: the law tests use it, and a batch core
for parameter studies builds on it. Timing matches the nodes: the controller samples the plant every
``control_period_s`` and its command is held (zero-order hold) until the next sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.kinematics import (
    ConstantSlip,
    PlantState,
    SlipField,
    WheelGeometry,
    body_to_wheels,
    clamp_wheel_speeds,
    compensated_twist,
    integrate_plant,
    unicycle_step,
)
from formation_core.leader import (
    LeaderGains,
    LeaderMode,
    lateral_weight,
    leader_law,
    lyapunov_v2,
    tracking_error,
)
from formation_core.profiles import VelocityProfile, integrate_reference


@dataclass(frozen=True)
class LeaderRun:
    """Sampled trajectory of a leader run; arrays have one row per control sample."""

    time_s: NDArray[np.float64]
    pose: NDArray[np.float64]  # (n, 3) robot
    reference_pose: NDArray[np.float64]  # (n, 3) R_r
    reference_velocity: NDArray[np.float64]  # (n, 2) v_r, omega_r
    slip_estimate: NDArray[np.float64]  # (n, 2)
    lyapunov_v2: NDArray[np.float64]  # (n,)
    lyapunov_v1_rate: NDArray[np.float64]  # (n,)

    @property
    def position_error_m(self) -> NDArray[np.float64]:
        return np.hypot(*(self.pose[:, :2] - self.reference_pose[:, :2]).T)

    @property
    def rmse_m(self) -> float:
        return float(np.sqrt(np.mean(self.position_error_m**2)))


def simulate_leader(
    profile: VelocityProfile,
    reference_pose0: ArrayLike,
    pose0: ArrayLike,
    gains: LeaderGains,
    mode: LeaderMode,
    geometry: WheelGeometry,
    duration_s: float,
    slip: SlipField | None = None,
    control_period_s: float = 0.02,
    plant_substep_s: float = 1e-3,
    initial_slip_estimate: ArrayLike = (1.0, 1.0),
    prediction_s: float = 0.0,
) -> LeaderRun:
    """Run the leader law against a slipping plant and the reference robot."""
    slip = slip if slip is not None else ConstantSlip(1.0, 1.0)
    n = int(round(duration_s / control_period_s)) + 1
    state = PlantState(pose=np.asarray(pose0, dtype=float), time_s=0.0)
    ref = np.asarray(reference_pose0, dtype=float)
    mu_hat = np.asarray(initial_slip_estimate, dtype=float).copy()
    if mode is LeaderMode.FIXED:
        mu_hat = np.ones(2)
    out_t = np.empty(n)
    out_pose = np.empty((n, 3))
    out_ref = np.empty((n, 3))
    out_refvel = np.empty((n, 2))
    out_mu = np.empty((n, 2))
    out_v2 = np.empty(n)
    out_v1r = np.empty(n)
    for k in range(n):
        t = k * control_period_s
        if k > 0:
            ref = integrate_reference(ref, profile, t - control_period_s, t)
        v_r, w_r, v_r_dot, _ = profile.evaluate(t)
        err = tracking_error(state.pose, ref)
        mu_true = slip.ratios(t, state.pose[0], state.pose[1])
        v2 = lyapunov_v2(err, lateral_weight(v_r, v_r_dot, gains, mode)[0], mu_hat, mu_true,
                         gains.adaptation_gain)
        # As the node: the first sample has no known period, so no prediction and no adaptation.
        if prediction_s > 0.0 and k > 0:
            err = tracking_error(
                unicycle_step(state.pose, state.v, state.omega, prediction_s),
                unicycle_step(ref, v_r, w_r, prediction_s),
            )
        cmd = leader_law(err, v_r, w_r, v_r_dot, gains, mode, geometry.half_track_m)
        out_t[k], out_pose[k], out_ref[k] = t, state.pose, ref
        out_refvel[k] = (v_r, w_r)
        out_mu[k] = mu_hat
        out_v2[k] = v2
        out_v1r[k] = cmd.lyapunov_v1_rate
        v_cmd, w_cmd = compensated_twist(cmd.v_desired, cmd.omega_desired, mu_hat, geometry)
        wheels, _ = clamp_wheel_speeds(
            body_to_wheels(v_cmd, w_cmd, geometry), geometry.max_wheel_speed_rad_s
        )
        if mode is not LeaderMode.FIXED and k > 0:
            mu_hat = np.clip(mu_hat + control_period_s * cmd.slip_rate, *gains.slip_bounds)
        state = integrate_plant(
            state, wheels, slip, geometry, t + control_period_s, plant_substep_s
        )
    return LeaderRun(out_t, out_pose, out_ref, out_refvel, out_mu, out_v2, out_v1r)
