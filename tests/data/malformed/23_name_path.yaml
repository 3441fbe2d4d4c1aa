# a topology name that escapes the run directory -> expect: name: must be a word
name: ../../etc/swarm
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
  - {name: f2, role: follower, initial_pose: [-0.1, -0.3, 0.0], offset: [-0.8, -0.3]}
edges: [leader -> f1, f1 -> f2]
