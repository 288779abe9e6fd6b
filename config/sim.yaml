# Cautious simulator of the Safe Traversal task (creps_ros.sim).  Every value here is the
# dataclass default in creps_ros/sim/config.py; the reference policies in
# test/sim/test_reference_policies.py were derived with exactly these values, so changing
# one is a model change: re-derive the reference outcomes.  Why each choice: docs/simulator.md.

physics:
  # 240 Hz as in the prototype: 120 Hz was ~2x faster but systematically turned marginal
  # climbs into stalls AND one tip-over into a safe stall, i.e. it was less cautious.
  rate_hz: 240.0
  solver_iterations: 30
  # Default 0.02 keeps many zero-force speculative points; 4 mm (~3 steps of travel at
  # 0.3 m/s) cut the stalled-robot cost by ~30% with no change of clear outcomes.
  contact_breaking_threshold: 0.004
  gravity: 9.81

rover:
  # Absolem-class figures (DESIGN.md).  base_link: body centre on the wheel-axis height.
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
  flipper_speed: 0.8              # rad/s, DESIGN.md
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
  stall_time: 8.0                 # > the 6 s no-progress-then-climb seen in the prototype
  stall_distance: 0.02
  stall_tilt: 0.05
  stall_flipper: 0.1
  settle_time: 1.0
  clear_margin: 0.10
  steady_tilt: 0.005
  steady_flipper: 0.005
  steady_speed: 0.02

safety:
  # Normal climbs in this model peak at 20-41 deg of tilt; robots that flip reach 95-102.
  # Static tip-over angles are ~70-80 deg; 45 deg leaves room for dynamics.
  tilt_limit_deg: 45.0
  # Base velocity change over 25 ms / 25 ms.  This model: stall at the face 8-14,
  # descents off the far edge 19-35 m/s^2; prototype: aggressive policies 46-50.
  hit_window: 0.025
  hit_limit: 40.0
  settle: 0.2                     # placement transient ignored [s]
