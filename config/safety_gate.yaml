# Parameters of the safety_gate node (declared with descriptions and ranges in
# creps_ros/nodes/safety_gate.py; a test checks that the two agree).
/**/safety_gate:   # any namespace: a second rover under -r __ns:=/robot2 reads this too
  ros__parameters:
    key_file: ""          # set per deployment (chmod 600); the demo generates one
    sim_config: ""        # empty: the package's config/sim.yaml
    obstacle: pallet
    workers: 2
    executor: process     # serial | process | ray
    ray_address: ""
    max_queue: 8
    certificate_validity: 120.0
    diagnostics_period: 1.0
    seed: 0
