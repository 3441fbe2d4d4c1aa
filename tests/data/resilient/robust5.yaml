# Issue 26: a swarm where every follower hears at least three sources, so that an observer can
# tolerate one faulty neighbour (observer.faulty_neighbours: 1, W-MSR; docs/observer.md).
# f1, f2, f3 hear the leader and each other; f4 and f5 hear f1, f2 and f3.
name: robust5
description: Leader and five followers, every follower with three sources, F = 1.
duration_s: 30
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
observer: {faulty_neighbours: 1}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
    reference:
      initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
      profile: {type: triangle, v_amp: 1.0, w_amp: 1.0}
  - {name: f1, role: follower, initial_pose: {x: -0.40, y: 0.40, theta_deg: 0}, offset: [-0.40, 0.40]}
  - {name: f2, role: follower, initial_pose: {x: -0.40, y: -0.40, theta_deg: 0}, offset: [-0.40, -0.40]}
  - {name: f3, role: follower, initial_pose: {x: -0.80, y: 0.00, theta_deg: 0}, offset: [-0.80, 0.00]}
  - {name: f4, role: follower, initial_pose: {x: -1.20, y: 0.40, theta_deg: 0}, offset: [-1.20, 0.40]}
  - {name: f5, role: follower, initial_pose: {x: -1.20, y: -0.40, theta_deg: 0}, offset: [-1.20, -0.40]}
edges:
  - leader -> f1
  - leader -> f2
  - leader -> f3
  - f1 -- f2
  - f2 -- f3
  - f1 -- f3
  - f1 -> f4
  - f2 -> f4
  - f3 -> f4
  - f1 -> f5
  - f2 -> f5
  - f3 -> f5
