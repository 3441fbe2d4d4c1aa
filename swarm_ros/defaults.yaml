# Defaults of every node: the one place where the paper's silent choices ([reading] in SPEC.md)
# are written down. A ROS 2 params file: pass it with `--ros-args --params-file` on a real install;
# topology files override any value per robot.
/**/sim_robot:
  ros__parameters:
    wheel_radius_m: 0.05          # [reading] r, not given in the paper
    half_track_m: 0.10            # [reading] R, not given in the paper
    max_wheel_speed_rad_s: 200.0  # clamp on |u_k|; 200 rad/s * 0.05 m = 10 m/s
    slip_left: 1.0                # true slip ratio mu_1 (wheel 1 = left) [reading]
    slip_right: 1.0               # true slip ratio mu_2 (wheel 2 = right)
    slip_ramp: []                 # [left, right, start_s, duration_s]: slip ramps to these
    slip_patches: []              # [x0, x1, y0, y1, left, right] per region of own slip, in a row
    pose_noise_m: 0.0             # std of Gaussian noise on the published x and y
    heading_noise_rad: 0.0        # std of Gaussian noise on the published heading
    measurement_delay_s: 0.0      # the pose published at t is the one of t - delay
    stamp_measurement: false      # stamp odometry with when its pose was measured (t - delay), not t
    noise_seed: 0                 # seed of the noise (a run is reproducible)
    rate_hz: 50.0                 # odometry (and control) rate: the swarm's one timing value
    max_substep_s: 0.001          # internal integration step (finer than the control rate)
    command_timeout_s: 0.5        # stop the robot after this long without a command
    cmd_vel_stamped: false        # geometry_msgs/TwistStamped instead of Twist
    world_frame: world            # frame_id of odometry (shared by all robots)
    initial_x_m: 0.0
    initial_y_m: 0.0
    initial_theta_rad: 0.0

/**/reference_robot:
  ros__parameters:
    rate_hz: 50.0
    profile: cosine               # cosine | constant | triangle
    # Paper Part 1: v_r = 3.25 cos(0.55 t), omega_r = 1.5 cos(0.5 t) [reading: signs lost]
    v_amp: 3.25
    v_freq: 0.55
    v_offset: 0.0
    w_amp: 1.5
    w_freq: 0.5
    w_offset: 0.0
    initial_x_m: 0.0
    initial_y_m: 0.0
    initial_theta_rad: 0.5235987755982988   # pi/6
    world_frame: world
    # the profile's t = 0 at the first tick heard, not at clock time 0: a swarm on system time
    # (swarm run --system-time) starts at no particular time of it
    from_first_tick: false

/**/leader_controller:
  ros__parameters:
    mode: adaptive                # adaptive (reversible law) | paper (as printed) | fixed (mu_hat = 1)
                                  # | paper_fixed (as printed, mu_hat = 1: the paper's baseline)
                                  # | open_loop (drive the reference velocities, no tracking)
    k0: 0.9                       # [reading] paper lists "k1 = 0.9, k2 = 10, k3 = 5"
    k10: 10.0
    k20: 5.0
    # beta is not given in the paper. 1.0 settles mu_hat within 2 % in ~11 s on the paper's
    # reversing reference at 50 Hz (tests/test_leader_law.py); from ~1.5 the sampled loop
    # overshoots (mu_hat up to 2.4 during the initial transient) and settles later.
    adaptation_gain_left: 1.0
    adaptation_gain_right: 1.0
    # Beyond the paper: slip identified from what the robot did (formation_core/adaptation.py,
    # docs/laws.md): a Kalman filter per wheel regresses the travel measured from pose increments
    # on the travel commanded (the noise is in the measurement, not in the command), so pose noise
    # does not bias it. identification_gain: the share of the way to the filter's slip taken per
    # step (0: off, the gradient law alone), in full once the filter's relative standard
    # deviation is under identification_confidence, none above twice that (a robot at rest
    # learns nothing); identification_slip_drift_per_s: how fast 1/mu may wander (patches).
    identification_gain: 0.5
    identification_slip_drift_per_s: 0.002
    identification_confidence: 0.01
    # the pose source's noise: 0 = estimated online from the residuals of the pose increments
    # (no declaration needed); a value fixes it
    pose_source_noise_m: 0.0
    pose_source_heading_noise_rad: 0.0
    identification_noise_time_s: 10.0   # forgetting time of the online noise estimate
    slip_min: 0.5                 # projection interval of mu_hat
    slip_max: 5.0
    initial_slip_estimate: 1.0
    reverse_smoothing_m_s: 0.2    # eps of kappa = k0 tanh(v_r / eps) in the reversible law
    zoh_compensation: true        # evaluate the law half a period ahead (command is held)
    wheel_radius_m: 0.05
    half_track_m: 0.10
    reference_timeout_s: 0.5      # stop the robot when the reference is older than this
    # what the robot can do (set by the topology from its wheel: r u_max, r u_max / R; here the
    # default wheel's): an odometry beyond twice it, or whose pose moved more than twice its
    # speeds allow (plus the tolerances), is refused and counted (refused_odometry); refused
    # this long, the next is taken afresh
    max_speed_m_s: 10.0
    max_turn_rate_rad_s: 100.0
    odometry_tolerance_m: 0.1
    odometry_tolerance_rad: 0.2
    odometry_restart_s: 0.5
    # the latency of a pose source that stamps on arrival (the topology's sensing.latency_s):
    # each pose is taken as measured that long before its stamp, and carried forward to now
    # with the commands sent since (a measurement-stamped source needs none of this)
    pose_latency_s: 0.0
    pose_stamped_at_measurement: false  # the pose source stamps with when it measured (sensing.stamp)
    cmd_vel_stamped: false
    # the slip map (issue 28, docs/slip_map.md), set by the topology's slip_map section:
    # slip_map_cell_m 0 = no map; else cells of that size over slip_map_bounds [x0, x1, y0, y1],
    # published every slip_map_period_s, the in-neighbours' (slip_map_neighbours) merged
    # slip_map_latency_s after their stamp; slip_map_file: a saved map to start from ("": none)
    slip_map_cell_m: 0.0
    slip_map_bounds: [-32.0, 32.0, -32.0, 32.0]
    slip_map_period_s: 0.2
    slip_map_latency_s: 0.1
    slip_map_drift_per_s: 0.002
    slip_map_neighbours: []
    slip_map_file: ""

/**/observer_node:
  ros__parameters:
    # the topology's faulty links into this observer, one entry per source (empty: perfect)
    link_sources: []              # the sources whose links are faulty
    link_drop: []                 # probability that a message of each source is lost
    link_delay_s: []              # added latency of each source's messages
    link_seed: []                 # seed of each link's losses
    link_outages: []              # [source index, start_s, duration_s] per outage, in a row
    # [source index, start_s, duration_s, x, y, v, omega, dx, dy] per window of false estimates
    # (NaN: the estimate's value kept; dx, dy shift the pose): a lying neighbour, for tests
    link_lies: []
    rate_hz: 50.0
    # Paper: Theta_i = I3, alpha1 = 800, beta1 = 20, alpha2 = 250, beta2 = 20. Integrated exactly,
    # so any gain is stable at any rate (explicit Euler diverges at these gains and 50 Hz).
    theta: 1.0
    alpha1: 800.0
    beta1: 20.0
    alpha2: 250.0
    beta2: 20.0
    neighbours: []                # the in-neighbours whose estimates this one hears
    # those of them nearer the leader (fewer hops): an ordered observer waits for their estimate
    # of this tick (formation_core.topology.hop_depths; the leader, when pinned, is always one)
    upstream: []
    leader: ""                    # the leader's name when this follower is pinned
    # Weight a_i0 of the leader's own state in a pinned observer's sums. The paper has 1; 10
    # (beyond the paper) keeps H positive definite and lets the freshest information dominate
    # the neighbours' older estimates: on rectangle.yaml it cuts the observer's v error from
    # 0.068 to 0.016 m/s RMS (docs/observer.md).
    leader_weight: 10.0
    # ordered | delay_aware | paper (docs/observer.md). paper: SPEC 3 as printed, inputs held
    # over a step; delay_aware: inputs carried from their stamps along their rates, v/omega rate
    # feedforward (beyond the paper), each hop a period older; ordered: the delay-aware law
    # answered in the graph's order within a tick, so every follower acts on the leader's
    # odometry of this tick whatever its hops (63-hop chain: 0.62 m -> ~1e-15 m).
    mode: ordered
    neighbour_timeout_s: 0.5      # a source silent this long drops out of the sums
    # the ordered mode refuses (and counts) a neighbour's sample that no robot of the leader's
    # kind could give, or that jumped from that neighbour's previous sample beyond what the two
    # samples' rates allow plus these tolerances (formation_core.observer.sample_problem)
    leader_max_speed_m_s: .inf    # the leader's wheel: r u_max (set by the topology)
    leader_max_turn_rate_rad_s: .inf  # r u_max / R
    plausibility_tolerance_m: 0.05
    plausibility_tolerance_rad: 0.1
    # every observer gates a neighbour whose estimate, carried to its own, disagrees with its
    # own prediction beyond these (the pose gates widen at the speed gates while nothing agrees;
    # after gate_hold_s of that, it starts again from its sources; formation_core.observer.Gate)
    gate_m: 1.0
    gate_rad: 1.0
    gate_m_s: 2.0
    gate_rad_s: 2.0
    gate_hold_s: 2.0
    # F: faulty neighbours to tolerate. An observer with at least 2F + 1 sources drops the F
    # most extreme values above and below its own per component before its step (W-MSR,
    # docs/observer.md); 0: every source summed (the paper)
    faulty_neighbours: 0
    leader_pose_latency_s: 0.0    # the leader's sensing.latency_s (its odometry stamped on arrival)
    leader_pose_stamped_at_measurement: false  # the leader's sensing.stamp is measurement
    world_frame: world

/**/follower_node:
  ros__parameters:
    mode: adaptive                # adaptive | fixed (mu_hat = 1)
    k1: 0.9                       # paper Part 2 follower gains
    k2: 1.6
    k3: 5.0
    # beyond the paper: below k3 the heading gain follows the target's speed, 2 |v_t| / sqrt(k2),
    # down to k3_min (docs/laws.md, formation_core/follower.py heading_gain); k3_min >= k3: the
    # paper's constant k3. reverse.yaml: followers within 5 cm after 7-8 s instead of 23-25 s.
    k3_min: 0.3
    # [reading] the paper gives no follower slip update (derivation: formation_core/follower.py).
    # beta = 3: triangle.yaml pooled formation RMSE over 10-30 s is 0.073 / 0.028 / 0.015 / 0.025 m
    # at beta = 0.5 / 1 / 3 / 10 (numpy reference model, docs/observer.md).
    adaptation_gain_left: 3.0
    adaptation_gain_right: 3.0
    adaptation_max_error_m: 1.0   # beyond the paper: no adaptation while |e| exceeds this (0: off)
    safety_filtered: false        # a safety filter sits before the plant: no adaptation on ticks it acted
    # slip identification from motion, as the leader's
    identification_gain: 0.5
    identification_slip_drift_per_s: 0.002
    identification_confidence: 0.01
    pose_source_noise_m: 0.0
    pose_source_heading_noise_rad: 0.0
    identification_noise_time_s: 10.0
    slip_min: 0.5
    slip_max: 5.0
    initial_slip_estimate: 1.0
    offset_x_m: 0.0               # desired position relative to the leader [m]
    offset_y_m: 0.0
    offset_frame: world           # world (paper: the shape keeps its orientation) | leader
    zoh_compensation: true
    wheel_radius_m: 0.05
    half_track_m: 0.10
    estimate_timeout_s: 0.5       # stop the robot when the leader estimate is older than this
    # what the robot can do (set by the topology from its wheel: r u_max, r u_max / R; here the
    # default wheel's): an odometry beyond twice it, or whose pose moved more than twice its
    # speeds allow (plus the tolerances), is refused and counted (refused_odometry); refused
    # this long, the next is taken afresh
    max_speed_m_s: 10.0
    max_turn_rate_rad_s: 100.0
    odometry_tolerance_m: 0.1
    odometry_tolerance_rad: 0.2
    odometry_restart_s: 0.5
    pose_latency_s: 0.0           # as the leader's
    # the slip map (issue 28, docs/slip_map.md), set by the topology's slip_map section:
    # slip_map_cell_m 0 = no map; else cells of that size over slip_map_bounds [x0, x1, y0, y1],
    # published every slip_map_period_s, the in-neighbours' (slip_map_neighbours) merged
    # slip_map_latency_s after their stamp; slip_map_file: a saved map to start from ("": none)
    slip_map_cell_m: 0.0
    slip_map_bounds: [-32.0, 32.0, -32.0, 32.0]
    slip_map_period_s: 0.2
    slip_map_latency_s: 0.1
    slip_map_drift_per_s: 0.002
    slip_map_neighbours: []
    slip_map_file: ""
    pose_stamped_at_measurement: false
    cmd_vel_stamped: false

/**/safety_filter:
  ros__parameters:
    # A CBF on look-ahead points (formation_core/safety.py, docs/safety.md); on when the topology
    # has a `safety:` section. The guarantee: centres never closer than min_separation_m (less a
    # discretisation bound of a few mm at 50 Hz).
    min_separation_m: 0.3         # d: least centre-to-centre distance (robots are ~0.25 m wide)
    lookahead_m: 0.05             # l: the controlled point ahead of the centre; costs 2 l of margin
    gamma: 5.0                    # [1/s] h' >= -gamma h; at most the control rate (gamma dt <= 1)
    sensing_radius_m: 2.0         # robots farther away are not constrained
    keep_right: 1.0               # deadlock breaking: turn right by this x the approach removed
    neighbour_timeout_s: 0.5      # a robot silent this long is taken at its last pose
    robots: []                    # set by the topology: the other robots running this filter
    uncooperative: []             # set by the topology: robots without one (avoided alone)
    frame_robot: ""               # set by the topology: whose velocity is the split's frame
    wheel_radius_m: 0.05
    half_track_m: 0.10
    cmd_vel_stamped: false
