# Beyond the paper (issue 7): the triangle swarm of paper Part 2 drives across two slip patches.
# Outside them every wheel slips by 1.5 (the paper's value); the swarm's path runs along the
# diagonal at about 0.32 m/s, so it is in "wet" (x in [4, 8]) from about t = 13 s to 26 s and on
# "sand" (x in [12, 15]) from about 38 s to 47 s, where the two wheels slip differently.
# Beyond the paper (issue 28): the robots share a slip map (1 m cells, docs/slip_map.md), so the
# followers, who cross each patch after the leader, meet it prepared.
name: patches
description: Triangle swarm crossing two slip patches with unequal wheel slip (beyond the paper).
duration_s: 60
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
slip_patches:
  - {name: wet, x: [4.0, 8.0], y: [-50.0, 50.0], left: 1.2, right: 1.9}
  - {name: sand, x: [12.0, 15.0], y: [-50.0, 50.0], left: 2.0, right: 1.4}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.10, y: 0.30, theta_deg: 0}
    reference:
      initial_pose: {x: 0.10, y: 0.30, theta_deg: 0}
      profile: {type: triangle, v_amp: 1.0, w_amp: 1.0}
  - {name: f1, role: follower, initial_pose: {x: -0.20, y: 0.50, theta_deg: 5}, offset: [-0.40, 0.10]}
  - {name: f2, role: follower, initial_pose: {x: -0.10, y: -0.30, theta_deg: 17}, offset: [-0.80, -0.30]}
  - {name: f3, role: follower, initial_pose: {x: 0.10, y: -0.10, theta_deg: 15}, offset: [-0.40, -0.50]}
edges:
  - leader -> f1
  - f1 -> f2
  - f2 -> f3
  - f3 -> f1
slip_map: {cell_m: 1.0}
