# The embedded "real" robot of sim_rover (parameter world: real, the default).  It differs
# from the cautious simulator's model family in ways the gate's variants do not span, as a
# real robot differs from any simulator (docs/simulator.md, "The embedded robot"):
#  * perception: the flipper controller's octomap from the simulated laser (the gate uses
#    the exact terrain height);
#  * physics fidelity: twice the physics rate and more solver iterations;
#  * the pallet as built: boards and blocks off by up to 4 mm (seeded by sim_rover's seed),
#    the deck sagging by up to 4 mm towards the middle and each deck board stepped by up to
#    4 mm along its run;
#  * a stated parameter set inside the gate's ranges but at none of its corners: a little
#    less grip, a heavier payload carried low and to the rear, a slow flipper driver.
physics:
  rate_hz: 480.0
  solver_iterations: 30
terrain:
  tolerance: 0.004
  warp: 0.004
perception:
  # Range noise of sim_rover's laser [m, std]; 0 in the measured runs (docs/demo.md): the
  # perception gap there is the octomap itself (voxels, occlusion, the watchdog).
  laser_range_noise: 0.0
model:
  terrain_friction: 0.93
  mass_scale: 1.15
  com_x: -0.01
  com_z: -0.005
  pitch_noise: 0.0
  height_noise: 0.0
  actuation_delay: 0.05          # whole control steps (25 ms)
