# Beyond the paper (issue 18): a swarm behind a leader that drives forwards and backwards. The
# reference runs at v_r = 0.6 cos(0.4 t) m/s, reversing every 7.9 s, turning gently; every wheel
# slips (1.5). f1 and f3 start 0.2 m beside their slots, f2 0.2 m behind. The paper's constant
# heading gain (k3 = 5) corrects a lateral offset at about v_t^2 / k3, some 23-25 s here; the
# heading gain scheduled on the target's speed (follower k3_min, docs/laws.md) brings every
# follower within 5 cm in under 10 s. Run it: `swarm run reverse.yaml`.
name: reverse
description: Leader reversing at up to 0.6 m/s; three followers start 0.2 m off their slots.
duration_s: 40
rate_hz: 50
defaults:
  slip: {left: 1.5, right: 1.5}
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
    reference:
      initial_pose: {x: 0.0, y: 0.0, theta_deg: 0}
      profile: {type: cosine, v_amp: 0.6, v_freq: 0.4, w_amp: 0.2, w_freq: 0.3}
  - {name: f1, role: follower, initial_pose: {x: -0.4, y: 0.6, theta_deg: 0}, offset: [-0.4, 0.4]}
  - {name: f2, role: follower, initial_pose: {x: -0.6, y: -0.4, theta_deg: 0}, offset: [-0.4, -0.4]}
  - {name: f3, role: follower, initial_pose: {x: -1.0, y: 0.2, theta_deg: 0}, offset: [-0.8, 0.0]}
edges:
  - leader -> f1
  - f1 -> f2
  - f2 -> f3
  - f3 -> f1
