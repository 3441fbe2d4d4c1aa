# a robot name that is not a ROS name -> expect: must start with a letter
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f-1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
  - {name: f2, role: follower, initial_pose: [-0.1, -0.3, 0.0], offset: [-0.8, -0.3]}
edges: [leader -> f-1, f-1 -> f2]
