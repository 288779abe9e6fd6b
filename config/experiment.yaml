# `python -m creps_ros experiment --profile NAME --out DIR` (creps_ros/experiments/):
# the paper's simulation-phase experiment (section IV, Figs. 4-5) as arms x initial
# policies x seeds, every sample judged over the gate's cautious variants.  Unknown or
# missing keys are errors; a profile's `context`, `reuse_batches`, `screen_stalls` (the
# learning batches stop a sample at its first stalled variant; default: config/sim.yaml)
# and `learning_reward` (paper: a learning sample's variants run their whole episode, as
# the paper's reward is the distance in 30 s; stop_at_unsafe: they stop at the first
# unsafe event; default: config/sim.yaml's cautious.learning_reward) are optional.  CREPS itself (epsilon, bounds, priority, reuse_batches unless the profile
# sets it) comes from config/creps.yaml; an arm only changes what its name says.

profiles:
  phase:                    # the paper-size simulation phase of one learner (~1 h here)
    iterations: 15
    samples: 150
    seeds: 1
    arms: [creps_gauss]
    initial_policies: [flat]
  phase_reuse:              # updates of 150 samples (from the third on), a third of them
    iterations: 15          # new: each update re-uses the previous 2 batches with importance
    samples: 50             # weights pi_now / pi_then (docs/results/sim_phase_reuse/)
    reuse_batches: 2
    seeds: 1
    arms: [creps_gauss]
    initial_policies: [flat]
  phase_screen:             # the phase profile, its learning batches stopping a sample at
    iterations: 15          # its first stalled variant, counted as not safe
    samples: 150            # (docs/results/sim_phase_screen/)
    screen_stalls: true
    seeds: 1
    arms: [creps_gauss]
    initial_policies: [flat]
  quick:                    # minutes on two cores: checks the pipeline, not the claims
    iterations: 2
    samples: 8              # cautious samples per iteration, every arm alike
    seeds: 1
    arms: [creps_gauss, creps_is, reps, cmaes]
    initial_policies: [flat, pitch_down]
    context: step_quick
  paper:                    # the paper's setting: every arm x both initial policies x 5
    learning_reward: paper  # seeds, each sample's variants run to their end
    iterations: 8           # 40 runs x 8 x 16 = 5120 cautious samples (40,960 trajectories)
    samples: 16
    seeds: 5
    arms: [creps_gauss, creps_is, reps, cmaes]
    initial_policies: [flat, pitch_down]
    context: step           # then the contextual part below
  paper_stop:               # the same, a learning sample stopped at its first unsafe event
    learning_reward: stop_at_unsafe   # (docs/results/experiment/: 3 seeds, ~3 h on two
    iterations: 8                     # shared cores, then ~20 min of context)
    samples: 16
    seeds: 3
    arms: [creps_gauss, creps_is, reps, cmaes]
    initial_policies: [flat, pitch_down]
    context: step
  full:                     # the paper's size: ~150 samples x 15 iterations, ~33 h on two
    learning_reward: paper  # cores; for more cores or a Ray cluster (--executor ray)
    iterations: 15
    samples: 150
    seeds: 3
    arms: [creps_gauss, creps_is, reps, cmaes]
    initial_policies: [flat, pitch_down]

# Initial upper-level Gaussians over omega = (front pitch gain, front height gain, front
# bias, rear pitch gain, rear height gain, rear bias), differing only in omega_1 (as in
# the paper's Fig. 4): `flat` is the learner's default (flat flippers stall safely at the
# pallet face: a safe local maximum); `pitch_down` starts omega_1 at -2, away from it.
initial_policies:
  flat:
    mean: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]
  pitch_down:
    mean: [-2.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    std: [1.0, 1.0, 0.5, 1.0, 1.0, 0.5]

# Arms.  method creps: ConstrainedREPS with `policy` (gaussian | importance_sampling) and
# the expected-safety bound `min_safety` (0: REPS, the same code unconstrained in safety;
# the within-limits bound of config/creps.yaml stays).  method cmaes: pycma's CMA-ES on the
# same 6 parameters (policy: gaussian, its own), population = samples, starting at the
# initial mean with the initial std per parameter, safety by cma.ConstrainedFitnessAL
# with per-sample constraints (safe >= min_safety, within limits >= the config's bound):
# CMA-ES has no expectation constraint, so it asks every sample to be safe.
arms:
  creps_gauss: {method: creps, policy: gaussian, min_safety: 0.8}
  creps_is: {method: creps, policy: importance_sampling, min_safety: 0.8}
  reps: {method: creps, policy: gaussian, min_safety: 0.0}
  cmaes: {method: cmaes, policy: gaussian, min_safety: 0.8}

# Contexts (optional; a profile's `context` names one): the obstacle's height as the
# context s, uniform in `heights` [m] per sample, one contextual CREPS run of `arm` (a
# gaussian CREPS arm: its linear-Gaussian policy takes phi(s)) against one context-free
# run per `eval_heights` entry, each with samples / len(eval_heights) per iteration (the
# same total budget); every final policy judged on `fresh_samples` new samples per height
# (creps_ros/experiments/context.py).
contexts:
  step:                     # per seed 8 x 24 + 3 x 8 x 8 = 384 samples learning, 96 fresh
    obstacle: step
    heights: [0.06, 0.20]
    eval_heights: [0.08, 0.13, 0.18]
    iterations: 8
    samples: 24
    seeds: 2
    arm: creps_gauss
    initial_policy: flat
    fresh_samples: 16
  step_quick:
    obstacle: step
    heights: [0.06, 0.20]
    eval_heights: [0.08, 0.18]
    iterations: 2
    samples: 8
    seeds: 1
    arm: creps_gauss
    initial_policy: flat
    fresh_samples: 4
