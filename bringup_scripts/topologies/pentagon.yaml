# Paper Fig. 10 (right): one leader and five followers on a pentagon (radius 0.6 m) around it.
# Undirected ring of followers; f1 and f3 hear the leader.
name: pentagon
description: Leader at the centre of a pentagon of five followers, undirected ring, two pinned.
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
  # vertices at 90 + 72 k degrees, radius 0.6 m
  - {name: f1, role: follower, initial_pose: {x: 0.10, y: 0.50, theta_deg: 0}, offset: [0.0, 0.600]}
  - {name: f2, role: follower, initial_pose: {x: -0.50, y: 0.30, theta_deg: 10}, offset: [-0.571, 0.185]}
  - {name: f3, role: follower, initial_pose: {x: -0.40, y: -0.40, theta_deg: -10}, offset: [-0.353, -0.485]}
  - {name: f4, role: follower, initial_pose: {x: 0.30, y: -0.60, theta_deg: 5}, offset: [0.353, -0.485]}
  - {name: f5, role: follower, initial_pose: {x: 0.70, y: 0.10, theta_deg: 0}, offset: [0.571, 0.185]}
edges:
  - leader -> f1
  - leader -> f3
  - f1 -- f2
  - f2 -- f3
  - f3 -- f4
  - f4 -- f5
  - f5 -- f1
formations:
  line: {f1: [-0.40, 0.0], f2: [-0.80, 0.0], f3: [-1.20, 0.0], f4: [-1.60, 0.0], f5: [-2.00, 0.0]}
