# an explicit !!timestamp tag on an impossible date (PyYAML raises AttributeError) -> expect: not valid YAML (a value that cannot be read as its type
duration_s: !!timestamp 2020-13-45
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
edges: [leader -> f1]
