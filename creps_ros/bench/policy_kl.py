"""How far one CREPS update moves the Gaussian policy, against the KL bound epsilon.

    python -m creps_ros.bench.policy_kl [--trials 200] [--sizes 10 150] [--epsilon 0.5]

The update bounds KL(p || q) of the *sample weights* by epsilon; the Gaussian refitted to
those weights moves further, since a weighted fit to N samples of a 6-D Gaussian carries
its own sampling error. For each size, ``trials`` independent updates of the paper's
6-parameter policy (mean 0, covariance 0.36 I) on the package's toy problem
(``SafeRegionProblem``, bounds 0.8 and 0.9) report KL(new policy || old policy): with the
CREPS weights, with uniform weights (the refit's sampling error alone), and with
``limit_policy_kl`` (the refit interpolated back into the trust region).
"""

from __future__ import annotations

import argparse
import platform

import numpy as np

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings


def one_update(n: int, epsilon: float, seed: int, limit: bool) -> tuple[float, float, float]:
    """(policy KL, weight KL, policy KL of a uniform-weight refit) of one update."""
    settings = CrepsSettings(epsilon=epsilon, min_expected=(0.8, 0.9), n_samples=n,
                             limit_policy_kl=limit)
    policy = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    search = ConstrainedREPS(policy, settings, np.random.default_rng(seed))
    cands = search.ask()
    omegas = np.array([c.omega for c in cands])
    rewards, cons = SafeRegionProblem().evaluate(omegas, None, np.random.default_rng(seed + 1))
    for c, r, k in zip(cands, rewards, cons, strict=True):
        search.tell(c.id, r, k)
    record = search.update()
    uniform = policy.fit(omegas, np.full(n, 1.0 / n)).kl_divergence(policy)
    return record.policy_kl, record.result.kl, uniform


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 150])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--epsilon", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(f"creps_ros policy-KL benchmark ({platform.machine()}, numpy {np.__version__}): "
          f"6 parameters, epsilon {args.epsilon}, {args.trials} updates per size")
    print(f"{'N':>5} {'weights KL':>11} {'policy KL p50':>14} {'p90':>6} {'> eps':>6} "
          f"{'uniform p50':>12} {'limited p50':>12} {'p90':>6} {'max':>6}")
    for n in args.sizes:
        rows = np.array([one_update(n, args.epsilon, args.seed + 2 * t, False)
                         for t in range(args.trials)])
        lim = np.array([one_update(n, args.epsilon, args.seed + 2 * t, True)[0]
                        for t in range(args.trials)])
        pk, wk, uk = rows[:, 0], rows[:, 1], rows[:, 2]
        print(f"{n:>5} {np.median(wk):>11.3f} {np.median(pk):>14.3f} "
              f"{np.percentile(pk, 90):>6.2f} {np.mean(pk > args.epsilon):>6.0%} "
              f"{np.median(uk):>12.3f} {np.median(lim):>12.3f} {np.percentile(lim, 90):>6.2f} "
              f"{lim.max():>6.3f}")


if __name__ == "__main__":
    main()
