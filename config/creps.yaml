# CREPS learning settings (the learner node reads the same keys; see README).
creps:
  epsilon: 0.5              # KL bound per update (paper: trust region of REPS)
  min_expected_safety: 0.8  # lower bound on expected safety (paper: delta = 1 - 0.8)
  min_expected_within_limits: 0.9  # lower bound on expected fraction within flipper limits
  n_samples: 150            # rollouts per iteration (paper: ~150)
  n_iterations: 15          # simulation-phase iterations (paper: 10-30)
  reuse_batches: 0          # previous batches re-used with importance weights
  policy: gaussian          # gaussian | importance_sampling
  seed: 1
