# Paper Fig. 10 (left): one leader and four followers holding a rectangle behind it.
# Undirected ring of followers (f1 -- f2 -- f4 -- f3 -- f1); only f1 hears the leader.
name: rectangle
description: Leader and four followers in a rectangle, undirected ring, one pinned follower.
duration_s: 60
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
    reference:
      initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
      profile: {type: triangle, v_amp: 1.0, w_amp: 1.0}
  - {name: f1, role: follower, initial_pose: {x: -0.30, y: 0.45, theta_deg: 10}, offset: [-0.40, 0.30]}
  - {name: f2, role: follower, initial_pose: {x: -0.50, y: -0.20, theta_deg: -5}, offset: [-0.40, -0.30]}
  - {name: f3, role: follower, initial_pose: {x: -0.90, y: 0.20, theta_deg: 0}, offset: [-1.00, 0.30]}
  - {name: f4, role: follower, initial_pose: {x: -1.10, y: -0.40, theta_deg: 8}, offset: [-1.00, -0.30]}
edges:
  - leader -> f1
  - f1 -- f2
  - f2 -- f4
  - f4 -- f3
  - f3 -- f1
formations:
  line: {f1: [-0.40, 0.0], f2: [-0.80, 0.0], f3: [-1.20, 0.0], f4: [-1.60, 0.0]}
