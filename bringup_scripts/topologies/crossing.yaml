# Collisions (issue 7): f1 and f2 start on each other's side of the formation, so that their
# paths to their slots cross, and f1's crosses the leader's (without a filter f1 and f2 pass 0.26 m
# apart at t = 1.0 s; f1 starts at x = -0.30 since the slip is learnt in a
# fraction of a second and the leader no longer lags at the start). The safety filter keeps every
# two robots' centres at least min_separation_m apart (a control barrier function on look-ahead
# points, docs/safety.md);
# the followers filter, the leader keeps to its reference and is given way to.
# Links as in triangle.yaml; every wheel slips (1.5).
name: crossing
description: Followers cross to their slots, f1 through the leader's path; safety filter, d = 0.3 m.
duration_s: 30
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
safety: {min_separation_m: 0.3}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
    reference:
      initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
      profile: {type: triangle, v_amp: 1.0, w_amp: 1.0}
  - {name: f1, role: follower, initial_pose: {x: -0.30, y: -0.45, theta_deg: 90}, offset: [-0.60, 0.40]}
  - {name: f2, role: follower, initial_pose: {x: -0.65, y: 0.45, theta_deg: -90}, offset: [-0.60, -0.40]}
  - {name: f3, role: follower, initial_pose: {x: -1.25, y: 0.0, theta_deg: 0}, offset: [-1.20, 0.0]}
edges:
  - leader -> f1
  - f1 -> f2
  - f2 -> f3
  - f3 -> f1
