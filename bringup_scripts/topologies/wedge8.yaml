# Eight followers in a wedge behind the leader on a sparse directed tree: only f1 hears the
# leader, and the estimate travels down each arm (f8 is five hops away).
#   hops: f1 1 | f2 f3 2 | f4 f5 3 | f6 f7 4 | f8 5
name: wedge8
description: Eight followers in a wedge, sparse directed graph, up to five hops from the leader.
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
  - {name: f1, role: follower, initial_pose: {x: -0.45, y: 0.30, theta_deg: 0}, offset: [-0.40, 0.40]}
  - {name: f2, role: follower, initial_pose: {x: -0.30, y: -0.45, theta_deg: 5}, offset: [-0.40, -0.40]}
  - {name: f3, role: follower, initial_pose: {x: -0.90, y: 0.70, theta_deg: -5}, offset: [-0.80, 0.80]}
  - {name: f4, role: follower, initial_pose: {x: -0.70, y: -0.90, theta_deg: 0}, offset: [-0.80, -0.80]}
  - {name: f5, role: follower, initial_pose: {x: -1.10, y: 1.30, theta_deg: 10}, offset: [-1.20, 1.20]}
  - {name: f6, role: follower, initial_pose: {x: -1.30, y: -1.10, theta_deg: -10}, offset: [-1.20, -1.20]}
  - {name: f7, role: follower, initial_pose: {x: -1.70, y: 1.50, theta_deg: 0}, offset: [-1.60, 1.60]}
  - {name: f8, role: follower, initial_pose: {x: -1.50, y: -1.70, theta_deg: 0}, offset: [-1.60, -1.60]}
edges:
  - leader -> f1
  - f1 -> f2
  - f1 -> f3
  - f2 -> f4
  - f3 -> f5
  - f4 -> f6
  - f5 -> f7
  - f6 -> f8
  - f7 -- f8
formations:
  line: {f1: [-0.4, 0.0], f2: [-0.8, 0.0], f3: [-1.2, 0.0], f4: [-1.6, 0.0],
         f5: [-2.0, 0.0], f6: [-2.4, 0.0], f7: [-2.8, 0.0], f8: [-3.2, 0.0]}
