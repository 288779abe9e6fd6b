# Parameters of the sim_rover node (declared with descriptions and ranges in
# creps_ros/nodes/sim_rover.py; a test checks that the two agree).
/**/sim_rover:   # any namespace: a second rover under -r __ns:=/robot2 reads this too
  ros__parameters:
    sim_config: ""
    obstacle: pallet
    seed: 7
    world: real
    world_config: ""
    real_time_factor: 1.0   # lock-step: at most
    lockstep: false         # make demo sets true (and the controller's lockstep with it)
    command_latency: 0.025  # lock-step: the controller's commands applied this late [sim s]
    settle_time: 0.5        # lock-step: after a reset, then hold for a drive command [sim s]
    stall_grace: 5.0        # lock-step: log a missing answer after this long [wall s]
    scan_rate: 10.0
    imu_rate: 40.0
    pace_period: 30.0     # log the real-time factor reached this often (wall s; 0: never)
    joint_names: [front_left_flipper_j, front_right_flipper_j, rear_left_flipper_j,
                  rear_right_flipper_j]
    command_timeout: 0.5
    max_accel: 1.0
    max_speed: 1.0
