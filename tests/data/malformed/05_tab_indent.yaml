# a tab used for indentation -> expect: cannot start any token
robots:
	- {name: leader, role: leader, initial_pose: [0, 0, 0]}
