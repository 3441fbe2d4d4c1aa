"""The leader alone in the numpy reference model (a one-robot :mod:`formation_core.swarm_model`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_core.adaptation import IdentifierGains
from formation_core.kinematics import ConstantSlip, SlipField, WheelGeometry
from formation_core.leader import LeaderGains, LeaderMode
from formation_core.profiles import VelocityProfile
from formation_core.scenario import RobotConfig, SwarmConfig
from formation_core.swarm_model import simulate_swarm
from formation_core.topology import Role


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
    initial_slip_estimate: float = 1.0,
    zoh_compensation: bool = False,
    identifier: IdentifierGains | None = None,
) -> LeaderRun:
    """Run the leader law against a slipping plant and the reference robot (with ``identifier``,
    the slip identification from motion as well)."""
    robot = RobotConfig(
        "leader", Role.LEADER, tuple(float(c) for c in np.asarray(pose0)),  # type: ignore[arg-type]
        geometry, slip or ConstantSlip(), zoh_compensation, initial_slip_estimate,
        leader_gains=gains, leader_mode=mode, identifier=identifier,
    )
    config = SwarmConfig((robot,), (), profile,
                         tuple(float(c) for c in np.asarray(reference_pose0)),  # type: ignore[arg-type]
                         1.0 / control_period_s, plant_substep_s)
    run = simulate_swarm(config, duration_s)
    return LeaderRun(run.time_s, run.pose[:, 0], run.reference_pose, run.reference_velocity,
                     run.slip_estimate[:, 0], run.lyapunov_v2, run.lyapunov_v1_rate)
