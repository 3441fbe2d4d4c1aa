# Paper Part 2 (Figs. 5-9): one leader, three followers in a triangle; every wheel slips (1.5).
# The paper's lengths are read as centimetres and run in metres (SPEC 5 [reading]).
# Only f1 hears the leader; the estimate goes round the cycle f1 -> f2 -> f3 -> f1.
name: triangle
description: Paper Part 2 - leader and three followers, directed cycle, slip 1.5 on every wheel.
duration_s: 60
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.10, y: 0.30, theta_deg: 0}
    reference:
      initial_pose: {x: 0.10, y: 0.30, theta_deg: 0}
      # omega_0 = sin t / (1 + cos^2 t), v_0 = |sin t / (1 + cos^2 t)| [m/s]
      profile: {type: triangle, v_amp: 1.0, w_amp: 1.0}
  - {name: f1, role: follower, initial_pose: {x: -0.20, y: 0.50, theta_deg: 5}, offset: [-0.40, 0.10]}
  - {name: f2, role: follower, initial_pose: {x: -0.10, y: -0.30, theta_deg: 17}, offset: [-0.80, -0.30]}
  - {name: f3, role: follower, initial_pose: {x: 0.10, y: -0.10, theta_deg: 15}, offset: [-0.40, -0.50]}
edges:
  - leader -> f1
  - f1 -> f2
  - f2 -> f3
  - f3 -> f1
formations:
  line:
    f1: [-0.40, 0.0]
    f2: [-0.80, 0.0]
    f3: [-1.20, 0.0]
