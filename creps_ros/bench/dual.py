"""Benchmark of one CREPS update (dual solve + weights) for growing sample counts.

    python -m creps_ros.bench.dual [--repeats 50] [--sizes 150 1000 10000]

Problem: 6-D policy parameters, a 2-D context matched by 2 features, 2 constraints
(a safety indicator that the reward optimum violates, and a joint-limit indicator),
minimum expected values 0.8 and 0.9, KL bound 0.5. Each repeat draws a new data
set, so the figures cover feasible and infeasible updates alike.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from creps_ros.core.creps import solve


def make_problem(n: int, rng: np.random.Generator) -> dict:
    contexts = rng.uniform(-1.0, 1.0, size=(n, 2))
    omegas = rng.normal(0.0, 1.0, size=(n, 6))
    target = np.zeros((n, 6))
    target[:, 0] = 0.8 * contexts[:, 0]
    target[:, 1] = -0.5 * contexts[:, 1]
    rewards = -np.sum((omegas - target) ** 2, axis=1)
    safe = (omegas[:, 0] + 0.3 * omegas[:, 2] > 0.4).astype(float)
    within_limits = (np.max(np.abs(omegas), axis=1) < 2.0).astype(float)
    return {"rewards": rewards, "constraints": np.stack([safe, within_limits], axis=1),
            "features": contexts}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[150, 1000, 10000])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--epsilon", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    print(f"creps_ros dual benchmark  ({platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}, numpy {np.__version__})")
    print("2 constraints (min expected 0.8, 0.9), 2 context features, "
          f"epsilon {args.epsilon}, {args.repeats} data sets per size")
    header = (f"{'N':>7} {'median ms':>10} {'p90 ms':>8} {'iters':>6} {'feasible':>9} "
              f"{'max KL-eps':>11} {'min slack':>10}")
    print(header)
    rng = np.random.default_rng(args.seed)
    for n in args.sizes:
        problems = [make_problem(n, rng) for _ in range(args.repeats)]
        solve(**problems[0], epsilon=args.epsilon, min_expected=[0.8, 0.9])  # warm-up
        times, iters, feasible, kl_excess, slack = [], [], 0, [], []
        for prob in problems:
            t0 = time.perf_counter()
            res = solve(**prob, epsilon=args.epsilon, min_expected=[0.8, 0.9])
            times.append(time.perf_counter() - t0)
            iters.append(res.iterations)
            feasible += res.feasible
            kl_excess.append(res.kl - args.epsilon)
            if res.feasible:
                slack.append(res.constraint_slack.min())
        t = np.array(times) * 1e3
        print(f"{n:>7} {np.median(t):>10.2f} {np.percentile(t, 90):>8.2f} "
              f"{np.median(iters):>6.0f} {feasible:>5}/{len(problems):<3} "
              f"{max(kl_excess):>11.1e} {min(slack) if slack else float('nan'):>10.1e}")


if __name__ == "__main__":
    main()
