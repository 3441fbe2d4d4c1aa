"""Topic names: the one place they are spelled.

Nodes run in the robot's namespace and use the relative names; tools that see the whole swarm
(bringup, recorder, report) use :func:`qualified`.
"""
from __future__ import annotations

CLOCK = "/clock"
# std_msgs/String (JSON: name, robots), transient local: a bringup running part of a swarm says
# that all its subscriptions, also to robots hosted elsewhere, are matched (bringup_scripts/run.py)
BRINGUPS = "/swarm/bringups"
ODOM = "odom"  # nav_msgs/Odometry: the localization-grade pose the laws use (world frame)
GROUND_TRUTH = "ground_truth"  # nav_msgs/Odometry: the exact pose, when odom is noisy or late (sim)
WHEEL_ODOM = "wheel_odom"  # nav_msgs/Odometry: encoder dead reckoning (<robot>/odom frame), sim
CMD_VEL = "cmd_vel"  # geometry_msgs/Twist (TwistStamped by parameter)
REFERENCE = "reference"  # nav_msgs/Odometry of the virtual reference robot (leader only)
# geometry_msgs/Vector3Stamped on the ticks a count changed: x = inputs refused as no robot of
# their kind could give them, y = neighbours' estimates gated (observer_node: REFUSED_ESTIMATES;
# the controllers: REFUSED_ODOMETRY, x only)
REFUSED_ESTIMATES = "refused_estimates"
REFUSED_ODOMETRY = "refused_odometry"
REFUSED_MAPS = "refused_maps"  # geometry_msgs/Vector3Stamped: x = neighbours' slip maps refused
# topics a clean run leaves without a message
ON_EVENT = (REFUSED_ESTIMATES, REFUSED_ODOMETRY, REFUSED_MAPS)
SLIP_MAP = "slip_map"  # swarm_interfaces/SlipMap: a controller's slip map (issue 28)
SLIP_MAP_TYPE = "swarm_interfaces/msg/SlipMap"
SLIP_ESTIMATE = "slip_estimate"  # geometry_msgs/Vector3Stamped: x = mu_hat_left, y = mu_hat_right
# geometry_msgs/Vector3Stamped: x, y = 1-sigma of mu_hat_left, mu_hat_right; z = identifier share
SLIP_UNCERTAINTY = "slip_uncertainty"
# geometry_msgs/Vector3Stamped, 1 Hz: the pose source's noise, x [m], y [rad]; z = 1 declared
POSE_NOISE = "pose_noise"
SLIP_TRUE = "slip_true"  # geometry_msgs/Vector3Stamped: the sim's true (mu_left, mu_right)
TRACKING_ERROR = "tracking_error"  # geometry_msgs/Vector3Stamped: x_e, y_e, theta_e (leader)
LEADER_ESTIMATE = "leader_estimate"  # follower's estimate of the leader's state (ESTIMATE_TYPE)
FORMATION_ERROR = "formation_error"  # follower's x_e, y_e, theta_e to its target
FORMATION_OFFSET = "formation_offset"  # follower's offset in use, world frame (x, y)
ESTIMATE_TYPE = "swarm_interfaces/msg/LeaderEstimate"
# what leader_estimate was in bags of older versions: x, y, theta, v, omega as joints, their rates
# in ``velocity``, no joints for "no estimate" (swarm report still reads them)
JOINT_STATE_ESTIMATE_TYPE = "sensor_msgs/msg/JointState"
# tf2_msgs/TFMessage: every simulated robot's world -> <robot>/odom -> <robot>/base_link, each
# tick (sim_robot/node.py), as diff_drive_controller and a localization node lay them out
TF = "/tf"
TF_TYPE = "tf2_msgs/msg/TFMessage"

# diagnostic_msgs/DiagnosticArray: what degraded during a run (a robot lockstep stopped waiting
# for, a robot process that died), written into the bag by the supervisor as it happens
DIAGNOSTICS = "/diagnostics"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
LOCKSTEP_STATUS = "swarm: lockstep"  # DiagnosticStatus.name of a lockstep give-up
HOST_STATUS = "swarm: host"  # ... of a robot process that exited during the run

ODOM_TYPE = "nav_msgs/msg/Odometry"
VECTOR_TYPE = "geometry_msgs/msg/Vector3Stamped"


def qualified(robot: str, name: str) -> str:
    """Absolute topic ``/<robot>/<name>``."""
    return f"/{robot}/{name}"


def cmd_vel_type(stamped: bool) -> str:
    return "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"


# the safety filter (between a controller and its plant, when the topology asks for one)
CMD_VEL_NOMINAL = "cmd_vel_nominal"  # the controller's command before the filter (cmd_vel's type)
SAFETY = "safety"  # geometry_msgs/Vector3Stamped: x = nearest robot [m] (-1: none), y = constraints
#                    acting (violated by the nominal command), z = |u - u_nom| [m/s]; stamped with
#                    the odometry time it answers
