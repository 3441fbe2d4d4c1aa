# theta and theta_deg both given -> expect: give theta or theta_deg, not both
robots:
  - {name: leader, role: leader, initial_pose: {x: 0, y: 0, theta: 1, theta_deg: 57}}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
  - {name: f2, role: follower, initial_pose: [-0.1, -0.3, 0.0], offset: [-0.8, -0.3]}
edges: [leader -> f1, f1 -> f2]
