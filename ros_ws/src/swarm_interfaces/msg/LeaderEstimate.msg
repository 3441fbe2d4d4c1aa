# A follower's estimate of the leader's state, with its time derivatives (the distributed
# observer's output, /<robot>/leader_estimate). One message per control tick.

# stamp: the time the estimate holds at; frame_id: the frame of the pose (the swarm's world frame)
std_msgs/Header header

# false: "no estimate at this tick" (no live source yet, or isolated): every number below is 0
bool valid

# the leader's pose in header.frame_id
float64 x          # [m]
float64 y          # [m]
float64 theta      # [rad]
# its body speeds
float64 v          # [m/s]
float64 omega      # [rad/s]

# their time derivatives (the pose rates in the world frame)
float64 x_rate     # [m/s]
float64 y_rate     # [m/s]
float64 theta_rate # [rad/s]
float64 v_rate     # [m/s^2]
float64 omega_rate # [rad/s^2]
