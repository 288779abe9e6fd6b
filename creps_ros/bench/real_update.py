"""How far one real-phase update moves the policy on 10 episodes: signal against noise.

    python -m creps_ros.bench.real_update [--repeats 200] [--episodes 10] [--seed 0]
                                          [--one-part]

The learner's real update (a fresh ``ConstrainedREPS`` per update, ``add`` per episode,
``update()``), with the shipped settings of config/creps.yaml (epsilon 0.5, bounds 0.8 /
0.9), on batches drawn from the policy after one real update. That policy is the shipped
simulation-phase policy (config/policies/pallet_sim.json) after one update, with today's
plain update, on a batch like the demo's first (the 6 of 10 samples lowest along the
informative direction ``u`` stall, the rest cross). ``u`` is the diagonal of that policy's
whitened frame, ``(1, ..., 1) / sqrt(n)``.

Episodes: a crossing earns 0.98 +- 0.003 (the spread of the demo's crossings with the
clear stop, docs/demo.md), a stall 0.055 +- 0.003; every episode is safe and within the
flipper limits. Batches, each drawn anew per repeat:

* ``pure noise``: all cross;
* ``demo-like``: 9 cross, the sample lowest along ``u`` stalls;
* ``informative``: the half lowest along ``u`` stalls;

and each of these with its rewards (and outcomes) shuffled across the samples, which keeps
the rewards and takes away what they say about omega. For each, the mean shift of the
policy in standard deviations of the old policy (Mahalanobis; median and 90th percentile
over the repeats) and the progress along ``u`` (its mean), for today's update ("old":
plain refit, no noise floor) and the shipped one ("new": the refit relative to the current
policy and eta's noise floor from the std of the batch's crossing rewards), on the same
batches. Every draw comes from ``numpy.random.default_rng(seed + repeat)``.

Column ``p``: how often rewards unrelated to omega would move the mean as far as the new
update did on that batch (median over the repeats). With the relative refit and uniform
sampling weights the step in the old policy's whitened frame is ``sum_i c_i z_i``,
``c = p - q``; when the rewards do not depend on omega, ``c`` is independent of the
``z_i ~ N(0, I)``, so ``|step|^2 / |c|^2`` is exactly chi-square with ``n_params`` degrees
of freedom. It measures what one batch can tell: an informative batch and its shuffled
twin give overlapping values.

``--one-part`` adds the pure-noise batch with each part of the new update alone (the noise
floor with the plain refit; the relative refit without a floor).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform

import numpy as np
import scipy.linalg
from scipy.stats import chi2

from creps_ros.common.resources import config_path
from creps_ros.core.policies import load_policy
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, reward_noise_of
from creps_ros.learning.creps_config import load_learning_config

CROSS_REWARD, STALL_REWARD, REWARD_NOISE = 0.98, 0.055, 0.003
CASES = ("pure noise", "demo-like", "informative")

#: the issue's targets: pure-noise median, shuffled-informative median [old-policy std],
#: informative progress as a fraction of today's update
TARGETS = {"pure noise": 0.1, "informative shuffled": 0.15, "progress": 0.9}


def whitened(policy, omegas: np.ndarray) -> np.ndarray:
    """Samples in the policy's whitened frame: ``L^-1 (omega - mean)``."""
    chol = np.linalg.cholesky(policy.cov)
    return scipy.linalg.solve_triangular(chol, (omegas - policy.mean()).T, lower=True).T


def batch(policy, case: str, direction: np.ndarray, rng: np.random.Generator, n: int,
          shuffled: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(omegas (n, p), rewards (n,), crossed (n,)) of one batch of ``case``."""
    omegas = policy.sample(rng, n=n)
    proj = whitened(policy, omegas) @ direction
    crossed = np.ones(n, dtype=bool)
    if case == "demo-like":
        crossed[np.argmin(proj)] = False
    elif case == "informative":
        crossed = proj > np.median(proj)
    elif case == "first":  # the demo's first batch: 6 of 10 stall
        crossed = proj > np.quantile(proj, 0.6)
    elif case != "pure noise":
        raise ValueError(f"unknown case {case!r}")
    rewards = np.where(crossed, CROSS_REWARD, STALL_REWARD) + REWARD_NOISE * rng.normal(size=n)
    if shuffled:
        perm = rng.permutation(n)
        rewards, crossed = rewards[perm], crossed[perm]
    return omegas, rewards, crossed


def real_update(policy, settings: CrepsSettings, omegas: np.ndarray, rewards: np.ndarray,
                crossed: np.ndarray, rng: np.random.Generator, noise_from_crossings: bool):
    """The learner's real update on one batch: (new policy, its IterationRecord)."""
    search = ConstrainedREPS(policy, settings, rng)
    for omega, reward in zip(omegas, rewards, strict=True):
        search.add(omega, reward, [1.0, 1.0])
    noise = reward_noise_of(rewards[crossed]) if noise_from_crossings else None
    record = search.update(0.0 if noise_from_crossings and noise is None else noise)
    return search.policy, record


def settings_pair() -> tuple[CrepsSettings, CrepsSettings, bool]:
    """(today's update, the shipped real-phase update, whether it estimates the noise)."""
    cfg = load_learning_config(config_path("creps.yaml"))
    old = dataclasses.replace(cfg.settings, relative_refit=False, reward_noise=0.0)
    return old, cfg.real_settings, cfg.noise_from_crossings


def start_policy(old: CrepsSettings, seed: int, n: int):
    """The policy after one real update (module docstring) and its direction ``u``."""
    sim = load_policy(config_path("policies/pallet_sim.json"))
    direction = np.ones(sim.n_params) / np.sqrt(sim.n_params)
    rng = np.random.default_rng(seed)
    omegas, rewards, crossed = batch(sim, "first", direction, rng, n)
    policy, _ = real_update(sim, old, omegas, rewards, crossed, rng, False)
    return policy, direction


def measure(policy, direction: np.ndarray, settings: CrepsSettings, noise_from_crossings: bool,
            case: str, shuffled: bool, repeats: int, n: int, seed: int) -> dict[str, np.ndarray]:
    """Per repeat: mean shift [old std], progress along ``u`` [old std], step cut, and the
    chi-square tail of the step (module docstring; nan for a plain refit)."""
    shift, progress, cut, tail = [], [], [], []
    for t in range(repeats):
        rng = np.random.default_rng(seed + t)
        omegas, rewards, crossed = batch(policy, case, direction, rng, n, shuffled)
        new, record = real_update(policy, settings, omegas, rewards, crossed, rng,
                                  noise_from_crossings)
        step = whitened(policy, new.mean()[None, :])[0]
        shift.append(float(np.linalg.norm(step)))
        progress.append(float(step @ direction))
        cut.append(record.step_cut)
        c = record.result.weights - 1.0 / n
        tail.append(float(chi2.sf(step @ step / (c @ c), policy.n_params))
                    if settings.relative_refit and c @ c > 0 else float("nan"))
    return {"shift": np.array(shift), "progress": np.array(progress), "cut": np.array(cut),
            "tail": np.array(tail)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--one-part", action="store_true",
                        help="also each part of the new update alone, on pure noise")
    args = parser.parse_args(argv)
    old, new, estimate = settings_pair()
    policy, direction = start_policy(old, args.seed, args.episodes)
    print(f"creps_ros real-update benchmark ({platform.machine()}, numpy {np.__version__}): "
          f"{args.episodes} episodes per batch, {args.repeats} batches per case, epsilon "
          f"{new.epsilon}, noise_shift {new.noise_shift}, noise "
          f"{'from the crossing rewards' if estimate else f'{new.reward_noise:g}'}")
    print("mean shift in old-policy std (Mahalanobis): median / p90; progress along u: mean; "
          "cut: updates held at eta's noise floor")
    print(f"{'batch':<22} {'old p50':>8} {'p90':>6} {'new p50':>8} {'p90':>6} "
          f"{'old prog':>9} {'new prog':>9} {'cut':>5} {'p':>5}")
    figures = {}
    for case in CASES:
        for shuffled in (False, True):
            label = f"{case}{' shuffled' if shuffled else ''}"
            a = measure(policy, direction, old, False, case, shuffled, args.repeats,
                        args.episodes, args.seed + 1000)
            b = measure(policy, direction, new, estimate, case, shuffled, args.repeats,
                        args.episodes, args.seed + 1000)
            figures[label] = (a, b)
            print(f"{label:<22} {np.median(a['shift']):>8.3f} "
                  f"{np.percentile(a['shift'], 90):>6.3f} {np.median(b['shift']):>8.3f} "
                  f"{np.percentile(b['shift'], 90):>6.3f} {a['progress'].mean():>9.3f} "
                  f"{b['progress'].mean():>9.3f} {b['cut'].mean():>5.0%} "
                  f"{np.median(b['tail']):>5.2f}")
    if args.one_part:
        for label, settings, from_crossings in (
                ("noise, floor only", dataclasses.replace(new, relative_refit=False),
                 estimate),
                ("noise, relative only", new, False)):
            b = measure(policy, direction, settings, from_crossings, "pure noise", False,
                        args.repeats, args.episodes, args.seed + 1000)
            print(f"{label:<22} {'-':>8} {'-':>6} {np.median(b['shift']):>8.3f} "
                  f"{np.percentile(b['shift'], 90):>6.3f}")
    noise = np.median(figures["pure noise"][1]["shift"])
    shuffled = np.median(figures["informative shuffled"][1]["shift"])
    a, b = figures["informative"]
    ratio = b["progress"].mean() / a["progress"].mean()
    print(f"targets: pure noise median {noise:.3f} <= {TARGETS['pure noise']} "
          f"{'met' if noise <= TARGETS['pure noise'] else 'MISSED'}; informative shuffled "
          f"median {shuffled:.3f} <= {TARGETS['informative shuffled']} "
          f"{'met' if shuffled <= TARGETS['informative shuffled'] else 'MISSED'}; "
          f"informative progress {ratio:.0%} of the old update >= {TARGETS['progress']:.0%} "
          f"{'met' if ratio >= TARGETS['progress'] else 'MISSED'}")


if __name__ == "__main__":
    main()
