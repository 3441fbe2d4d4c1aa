# a rate whose period overflows a whole number of nanoseconds -> expect: rate_hz: must give a control period (1 / rate_hz) of a whole number of nanoseconds
rate_hz: 5.0e-324
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
edges: [leader -> f1]
