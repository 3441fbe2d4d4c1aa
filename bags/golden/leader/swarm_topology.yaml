# Paper Part 1 (Fig. 4): the leader alone tracks the virtual reference robot R_r while both of its
# wheels slip (mu = 1.5). Run it: `swarm run leader.yaml`. SPEC.md section 5 ("leader").
name: leader
description: Leader tracks the paper's reversing reference with slip 1.5 on both wheels.
duration_s: 60
rate_hz: 50
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.2, y: 0.15, theta_deg: 30}
    slip: {left: 1.5, right: 1.5}
    controller:
      mode: adaptive          # adaptive (default) | paper | fixed
    reference:
      initial_pose: {x: 0.0, y: 0.0, theta_deg: 30}
      # v_r = 3.25 cos(0.55 t) [m/s], omega_r = 1.5 cos(0.5 t) [rad/s]
      profile: {type: cosine, v_amp: 3.25, v_freq: 0.55, w_amp: 1.5, w_freq: 0.5}
