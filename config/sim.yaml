# Cautious simulator of the Safe Traversal task (creps_ros.sim).  Every value here is the
# dataclass default in creps_ros/sim/config.py; the reference policies in
# test/sim/test_reference_policies.py were derived with exactly these values, so changing
# one is a model change: re-derive the reference outcomes.  Why each choice: docs/simulator.md.

physics:
  # 240 Hz as in the prototype: 120 Hz was ~2x faster but systematically turned marginal
  # climbs into stalls AND one tip-over into a safe stall, i.e. it was less cautious.
  rate_hz: 240.0
  # Speed (docs/simulator.md, "Speed"): 20 iterations (from 30) and stop iterating at a
  # residual of 1e-4; reference outcomes unchanged.
  solver_iterations: 20
  solver_residual_threshold: 1.0e-4
  # Bullet's implicit friction cone.  The pyramid approximation (false) is ~25% faster
  # at the face but lets flat flippers climb a pallet yawed by 15 deg (friction up to
  # sqrt(2) x mu on the diagonals): not taken.
  cone_friction: true
  # Default 0.02 keeps many zero-force speculative points; 4 mm (~3 steps of travel at
  # 0.3 m/s) cut the stalled-robot cost by ~30% with no change of clear outcomes.
  contact_breaking_threshold: 0.004
  gravity: 9.81

rover:
  # Absolem-class figures (the rover of the paper's experiments).  base_link: body centre on the wheel-axis height.
  body_size: [0.50, 0.24, 0.14]
  body_z: 0.02
  body_mass: 20.0
  com_offset: [0.0, 0.0, 0.0]     # centre-of-mass variant knob [m]
  track_y: 0.20
  track_width: 0.10
  axis_x: 0.25
  wheel_radius: 0.09
  track_mass: 1.0                 # per main-track belt slab
  wheel_mass: 0.5                 # per sprocket
  tip_wheel_mass: 0.2
  flipper_y: 0.28                 # flippers outside the main tracks
  flipper_length: 0.35            # axis to tip-wheel centre
  flipper_tip_radius: 0.05
  flipper_width: 0.05
  flipper_mass: 1.0
  belt_mass: 0.1                  # per flipper belt slab
  belt_thickness: 0.02
  belt_protrusion: 0.002          # belt slab stands 2 mm proud of the caps/wheels
  belt_friction: 0.8              # rubber track on wood (combined with terrain 1.0)
  cap_friction: 0.0               # flipper side plates: no belt there
  # Tip wheel: 0.4 and below -> flat flippers stall at the pallet face (prototype and
  # paper); 0.5 and above -> the tip wheel walks up the 144 mm face.  A calibration knob,
  # not a measurement: docs/simulator.md.
  tip_friction: 0.3
  body_friction: 0.5
  track_max_force: 200.0          # N per belt slab; with 60 N the flipper belts stalled
  flipper_belt_max_force: 200.0   # on the pallet edge and nothing climbed
  wheel_max_force: 200.0          # N at the rim
  flipper_speed: 0.8              # rad/s
  flipper_torque: 60.0            # N m per flipper
  flipper_position_gain: 0.3
  flipper_limits: [-1.0471975511965976, 1.5707963267948966]   # -60 .. +90 deg
  scanner_size: [0.07, 0.07, 0.08]
  scanner_x: 0.10
  scanner_mass: 0.4
  scanner_friction: 0.5

terrain:
  kind: pallet                    # pallet | double_pallet | step | flat
  start_gap: 0.45                 # flat front-flipper tips to the obstacle face [m]
  yaw: 0.0                        # angled approach: obstacle yaw about its face centre
  step_height: 0.144
  step_length: 1.2
  step_width: 2.0
  along_length: true              # drive along the pallet's 1200 mm side
  friction: 1.0
  # A pallet as built (the embedded robot's world, config/real_world.yaml): each part off
  # by up to `tolerance` (seeded), the deck sagging by up to `warp`; 0 = the drawing.
  tolerance: 0.0
  warp: 0.0
  tolerance_seed: 0

episode:
  speed: 0.3
  duration: 30.0
  ramp_time: 1.0                  # avoids the ~13 m/s^2 start-up transient
  control_hz: 40.0                # 6 physics steps per control step
  lookahead: 0.20                 # in front of the body front
  start_x_jitter: 0.02            # uniform +-, from the episode seed
  start_yaw_jitter: 0.0175
  early_termination: true
  stop_on_unsafe: false
  topple_tilt_deg: 0.0            # > 0: the episode ends once the tilt exceeds it (toppled)
  stall_time: 8.0                 # > the 6 s no-progress-then-climb seen in the prototype
  stall_distance: 0.02
  stall_tilt: 0.05
  stall_flipper: 0.1
  # A robot standing still (pose, flippers and commands within 2 mm / 0.002 rad for 2 s)
  # is a stall at once: of 80 random policies none moved again once still this long
  # (docs/simulator.md, "Early termination"); grinding robots still need stall_time.
  still_time: 2.0
  still_distance: 0.002
  still_angle: 0.002
  settle_time: 0.5               # steady this long past the obstacle -> "clear"
  clear_margin: 0.10
  steady_tilt: 0.005
  steady_flipper: 0.005
  steady_speed: 0.02
  # Hooks for the uncertainty variants (0 = the nominal model).  Gaussian noise on what the
  # policy sees, from the episode seed's Generator: pitch new every control step, height
  # held for a scan period (the map changes at the scan rate).
  pitch_noise: 0.0                # std [rad]
  height_noise: 0.0               # std [m]
  actuation_delay: 0.0            # [s], rounded to control steps (command queue)

safety:
  # Normal climbs in this model peak at 20-41 deg of tilt; robots that flip reach 95-102.
  # Static tip-over angles are ~70-80 deg; 45 deg leaves room for dynamics.
  tilt_limit_deg: 45.0
  # Base velocity change over 25 ms / 25 ms.  This model: stall at the face 8-14,
  # descents off the far edge 19-35 m/s^2; prototype: aggressive policies 46-50.
  hit_window: 0.025
  hit_limit: 40.0
  settle: 0.2                     # placement transient ignored [s]

perception:
  # exact: analytic terrain through the robot's probe (fast; what learning uses).
  # octomap: simulated laser -> self-filter (points_in_box) -> TerrainMap, the robot's code;
  # ~15 ms of ray casting per scan, so ~2x the cost of a rollout (docs/simulator.md).
  source: exact
  # Probe footprint radius [m] of the exact source: 0 = the single point ahead (the
  # reference model).  The octomap source uses the robot's 0.04: with a single 2 cm voxel
  # column the height is often unknown (safe pose) and a cleared robot never settles.
  footprint_radius: 0.0
  map_footprint_radius: 0.04
  # Laser optical centre in base_link: 5 mm in front of the scanner housing, 1 cm below its
  # top.  From there the body hides the ground closer than ~0.54 m ahead of the body
  # centre: the probe (0.45 m) is known only from earlier scans (the map remembers).
  laser_mount: [0.14, 0.0, 0.16]
  scan_rate_hz: 10.0
  resolution: 0.02
  laser_azimuth: 64               # rays over +-60 deg
  laser_elevation: 24             # rays over laser_elevation_deg
  laser_elevation_deg: [-45.0, -3.0]  # steeper rays only hit the robot's own body
  laser_range_noise: 0.0
  self_filter_margin: 0.02        # self-filter boxes grown by this on every side [m]

uncertainty:
  # Ranges [low, high] of what we do not know about the real robot and its pallet.  The
  # cautious verdict runs variants at the range ends; the cautiousness benchmark draws
  # fresh values inside them (docs/simulator.md, "Cautious verdict").
  # Terrain friction multiplies every robot link's friction (Bullet's product rule): +-15%
  # (belts 0.68-0.92, tips 0.255-0.345).  Wider flips the task itself: at 0.80 the CLIMB
  # reference stalls (belts slip on the edge), at 1.20 flat flippers walk up the face, so
  # the worst-case reward of every policy would be a stall (docs/simulator.md).
  terrain_friction: [0.85, 1.15]
  # Body (payload) mass factor: 20 kg nominal; batteries/payload of an Absolem-class robot
  # vary by some kilograms, more likely up than down.
  mass_scale: [0.9, 1.25]
  # Centre-of-mass offset from the body centre [m]: payload placement and the CAD estimate;
  # a high or rear COM is what makes robots flip.
  com_x: [-0.03, 0.03]
  com_z: [-0.02, 0.04]
  # Sensor noise std: IMU orientation filter ~0.5 deg; height ahead ~half a 2 cm voxel.
  pitch_noise: [0.0, 0.0087]
  height_noise: [0.0, 0.01]
  # Flipper command latency: DDS (~1 ms) + ros2_control cycle + motor driver ramp-up.
  actuation_delay: [0.0, 0.1]

cautious:
  # ff8: 2^(6-3) fractional factorial at the range ends (8 variants); nominal+ff8: plus the
  # nominal model (9); full: all 64 corners.
  design: ff8
  # The verdict's tilt and hard-hit limits are the ground-truth ones times this factor
  # (45 deg -> 38.25 deg, 40 -> 34 m/s^2): margin against outcomes between the variants.
  threshold_scale: 0.85
  reward: worst                   # worst | mean | nominal
  stop_on_unsafe: false           # the gate sets it: the verdict is known at the first event
  # Variants start square on to the pallet (no yaw jitter): with both front flippers
  # meeting the face together some policies rear up to ~46 deg, which a start yawed by
  # more than ~0.15 deg avoids; 3 false-safe verdicts in 200 came from that.
  square_on: true
  # The gate (not the learner's batches) also runs every variant with the octomap height
  # from the simulated laser, the robot's perception path, and certifies only what is safe
  # on both; several times the verdict time (docs/simulator.md, "How cautious").
  gate_perception: false
  # The learner's batches (not the gate) stop a sample at its first variant that ends in the
  # stall stop and count it as not safe: never a false safe, and a stalled sample costs one
  # variant instead of eight; the learner then avoids stalls as it avoids unsafe samples
  # (docs/simulator.md, "Speed").
  screen_stalls: false
  # How a learning sample earns its reward (the gate's verdicts always stop at the first
  # unsafe event). stop_at_unsafe: every variant stops at its first unsafe event and an
  # unsafe sample runs no further variants, so it earns only the distance before the event
  # (reward alone then steers away from unsafe samples). paper: every variant runs its whole
  # 30 s as in the paper (reward = distance in 30 s, safety a separate 0/1), ending early
  # only once the robot tilts past topple_tilt_deg (toppled past recovery) or in the clear
  # and stall stops. The shipped policies were learned with stop_at_unsafe (docs/method.md).
  learning_reward: stop_at_unsafe
  topple_tilt_deg: 90.0
