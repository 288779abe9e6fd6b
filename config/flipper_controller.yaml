# Parameters of the flipper_controller node (declared with descriptions and ranges in
# creps_ros/nodes/flipper_controller.py; a test checks that the two agree).
/**/flipper_controller:   # any namespace: a second rover under -r __ns:=/robot2 reads this too
  ros__parameters:
    joint_names: [front_left_flipper_j, front_right_flipper_j, rear_left_flipper_j,
                  rear_right_flipper_j]
    rate_hz: 50.0
    imu_timeout: 0.2
    max_imu_stamp_offset: 1.0
    odom_timeout: 0.5
    points_timeout: 1.0
    max_probe_offset: 0.05
    safe_pose: [0.0, 0.0]
    # tilt shield (docs/nodes.md, "Tilt shield"): chosen from measured crossings and
    # rear-ups on sim_rover (docs/reliability.md); the ground truth's limit is 45 deg
    shield: true
    shield_latch_deg: 32.0
    shield_release_deg: 25.0
    recovery_pose: [0.0, 0.0]
    flipper_limits: [-1.0471975511965976, 1.5707963267948966]
    # laser frame in base_link and base_link height: values of the embedded simulated
    # rover (sim_rover); measure them on the real robot
    laser_mount: [0.14, 0.0, 0.16, 0.0, 0.0, 0.0]
    base_height: 0.092
    lookahead: 0.20
    front_offset: 0.25
    base_frame: base_link
    # flipper geometry of the embedded simulated rover, for ~/markers only
    flipper_axle_x: 0.25
    flipper_length: 0.35
    markers_rate_hz: 5.0   # ~/markers (visualization_msgs/MarkerArray); 0: off
    map_resolution: 0.02
    map_box_half_extent: 0.8   # 17.9 ms per 10k-point scan (1.0: 21.8 ms), see README
    map_process: true   # the octomap in a child process: scans never delay an IMU command
    key_file: ""   # set per deployment, e.g. /etc/creps_ros/gate.key (chmod 600)
    nonce_file: ""   # on the robot e.g. /var/lib/creps_ros/nonces.json (survives restarts)
    warn_period: 2.0
    max_cloud_points: 50000   # larger clouds are dropped unread (the rover's have ~10k)
    diagnostics_period: 1.0   # /diagnostics: mode, reasons, tilt (also at once on a shield latch)
    lockstep: false   # sim_rover's lock-step mode only (make demo sets it); never on a robot
    start_enabled: true
