# Parameters of the learner node (declared with descriptions and ranges in
# creps_ros/nodes/learner.py; a test checks that the two agree).
/**/learner:   # any namespace: a second rover under -r __ns:=/robot2 reads this too
  ros__parameters:
    key_file: ""          # the gate's key (chmod 600); set per deployment, the demo generates one
    state_dir: creps_state
    policy_kind: gaussian
    initial_mean: [0.0, 2.0, 0.3, 0.0, 0.0, 0.0]
    initial_std: [0.5, 1.0, 0.2, 0.5, 1.0, 0.2]
    initial_policy: ""    # a policy file, e.g. policies/pallet_sim.json (converged in simulation)
    learning_config: ""   # CREPS settings: config/creps.yaml unless a file is named here
    seed: 1
    max_tries: 10
    verdict_timeout: 120.0
    gate_silence_timeout: 30.0   # a goal the gate says nothing about this long is sent again [s]
    activation_timeout: 10.0
    speed: 0.3
    duration: 30.0
    reset_settle_time: 0.5   # = sim_rover settle_time (lock-step)
    # no tick (odometry with a controller state) for this long [wall s]: the rover stops
    # and the episode ends aborted; 0 waits (make demo sets 0 in lock-step)
    tick_timeout: 30.0
    # ticks of a running episode further apart than this on the robot's clock [s]: the
    # clock jumped, the episode ends aborted (0: no check)
    max_tick_gap: 1.0
    reset_service: ""
    min_update_episodes: 2
    # longer in the safe pose in total -> the episode is aborted (a crossing on sim_rover
    # spends 0.7-1 s there in perception gaps, so a tighter bound would drop crossings)
    max_safe_pose_time: 5.0
    # The simulator's clear stop on the robot: past clear_distance along the start heading
    # [m] and steady for clear_settle_time, the episode ends and the rest of its duration
    # counts at the measured speed. 0: every episode runs its whole duration (set it to
    # the course: the whole robot past the obstacle; make demo sets it from its world).
    clear_distance: 0.0
    clear_settle_time: 0.5
    clear_steady_pitch: 0.005
    clear_steady_flipper: 0.005
    clear_steady_speed: 0.02
    sim_iterations: 10
    sim_samples: 150
    sim_workers: 2
    sim_obstacle: pallet
