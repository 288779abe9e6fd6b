# CREPS learning settings: the one source for the learner node (its learning_config
# parameter names this file by default) and for `python -m creps_ros learn`.
creps:
  epsilon: 0.5              # KL bound per update (paper: trust region of REPS)
  min_expected_safety: 0.8  # lower bound on expected safety (paper: delta = 1 - 0.8)
  min_expected_within_limits: 0.9  # lower bound on expected fraction within flipper limits
  n_samples: 150            # rollouts per iteration (paper: ~150)
  n_iterations: 15          # simulation-phase iterations (paper: 10-30)
  reuse_batches: 0          # previous batches re-used with importance weights
  # an update that cannot meet every bound keeps each one it can, in this order, and
  # pushes the others as far as the KL bound allows (docs: "Infeasible updates")
  constraint_priority: [safety, within_limits]
  limit_policy_kl: false    # true: the refitted policy itself stays within epsilon
  # the update of small noisy batches (docs/method.md, "Small noisy batches"): the refit
  # measured relative to the current policy, and a noise floor for eta
  small_batch_update: real  # none | real | both: the phases whose updates use it
  # episode-reward noise [std, reward units] for eta's floor; 0: the real phase estimates
  # it from each batch's crossing rewards (their std: every difference among crossings
  # counts as noise; no floor with fewer than 3 crossings)
  reward_noise: 0.0
  noise_shift: 0.05         # RMS mean shift [old-policy std] that pure-noise rewards may cause
  policy: gaussian          # gaussian | importance_sampling
  seed: 1

# `python -m creps_ros learn` (--problem rover): a small CREPS run in the PyBullet rover
# simulator without ROS, sized for a few minutes on two cores.  CREPS itself (epsilon,
# bounds, policy kind) comes from the creps: section above.
demo:
  n_iterations: 5           # CREPS updates
  n_samples: 32             # rollouts per update (the paper uses ~150)
  executor: process         # serial | process | ray
  workers: 2
  obstacle: pallet          # preset of creps_ros/sim/obstacles.py
  # Initial Gaussian over omega = (front pitch gain, front height gain, front bias,
  # rear pitch gain, rear height gain, rear bias): centred on flat flippers (which stall
  # at the pallet face), wide enough that a few samples in the first batch cross it.
  initial_mean: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  initial_std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]
  seed: 1
