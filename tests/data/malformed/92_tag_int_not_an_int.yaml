# an explicit !!int tag on a word -> expect: not valid YAML (a value that cannot be read as its type: invalid literal for int()
rate_hz: !!int 'abc'
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
edges: [leader -> f1]
