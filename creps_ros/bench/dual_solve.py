"""Benchmark of one CREPS update (dual solve + weights) for growing sample counts.

    python -m creps_ros.bench.dual_solve [--repeats 30] [--sizes 150 1000 10000] [--rounds 3]

Problem: 6-D policy parameters, a 2-D context matched by 2 features, 2 constraints
(a safety indicator that the reward optimum violates, and a joint-limit indicator),
KL bound 0.5. Each repeat draws a new data set. The bounds are set against each data
set's prior expected values, one case per path through the solver:

* ``prior meets``: both bounds 0.05 below the prior (no phase 1);
* ``prior misses``: both 0.03 above it, reachable (phase 1 finds them, then the main solve);
* ``one unreachable``: safety 0.99, within-limits 0.03 above (infeasible update:
  within-limits kept, safety pushed as far as the trust region allows);
* ``shipped bounds``: 0.8 and 0.9, the learner's defaults (a mix of the above).

Beside each, in the same run, a plain reference: the same dual minimised by L-BFGS-B
on the raw data without any feasibility handling, normalisation or validation (where
the update is infeasible its dual is unbounded, and the reference runs to its
iteration limit; its time is then only a reference for cost, not an answer).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections import Counter

import numpy as np
from scipy.optimize import minimize

from creps_ros.core.creps import dual_value_and_grad, solve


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


CASES = {
    "prior meets": lambda prior: prior - 0.05,
    "prior misses": lambda prior: prior + 0.03,
    "one unreachable": lambda prior: np.array([0.99, prior[1] + 0.03]),
    "shipped bounds": lambda prior: np.array([0.8, 0.9]),
}


def reference_dual(prob: dict, bounds: np.ndarray, epsilon: float) -> None:
    """The dual by L-BFGS-B on raw data, nothing else (the cost floor of any solver)."""
    r, c, phi = prob["rewards"], prob["constraints"], prob["features"]
    n, m, d = r.size, c.shape[1], phi.shape[1]
    log_q = np.full(n, -np.log(n))

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        g, de, dg, dt = dual_value_and_grad(x[0], x[1:1 + m], x[1 + m:], r, c, bounds, phi,
                                            epsilon, log_q)
        return g, np.concatenate(([de], dg, dt))

    x0 = np.concatenate(([r.std() + 1e-12], np.zeros(m + d)))
    minimize(fun, x0, jac=True, method="L-BFGS-B",
             bounds=[(1e-8 * (r.std() + 1e-12), None)] + [(0.0, None)] * m + [(None, None)] * d,
             options={"maxiter": 300})


def path(res) -> str:
    """Which way the solver went: phase-1 outcomes per constraint, then the status."""
    stages = [s.split(": ")[1].split(" ")[0] for s in res.extra.get("phase1", [])]
    return "+".join([*stages, res.status]) if stages else res.status


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[150, 1000, 10000])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--epsilon", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3,
                        help="timings per data set, the fastest is kept (default 3)")
    args = parser.parse_args(argv)

    print(f"creps_ros dual benchmark  ({platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}, numpy {np.__version__})")
    print(f"2 constraints, 2 context features, epsilon {args.epsilon}, "
          f"{args.repeats} data sets per size and case; times in ms (median, p90 over the "
          f"data sets of the fastest of {args.rounds} timings each)")
    print(f"{'N':>6} {'case':<16} {'solve':>7} {'p90':>7} {'ref':>7} {'ratio':>6} "
          f"{'feasible':>9} {'max KL-eps':>10}  paths")
    rng = np.random.default_rng(args.seed)
    for n in args.sizes:
        problems = [make_problem(n, rng) for _ in range(args.repeats)]
        for case, bound_of in CASES.items():
            times, ref_times, feasible, kl_excess, paths = [], [], 0, [], Counter()
            for i, prob in enumerate(problems):
                bounds = np.clip(bound_of(prob["constraints"].mean(axis=0)), 0.0, 1.0)
                if i == 0:  # warm-up, not timed
                    solve(**prob, epsilon=args.epsilon, min_expected=bounds)
                # alternate the two so that machine noise hits both alike; the fastest of
                # --rounds timings per data set (other jobs only ever add time)
                best, best_ref = float("inf"), float("inf")
                for _ in range(args.rounds):
                    t0 = time.perf_counter()
                    res = solve(**prob, epsilon=args.epsilon, min_expected=bounds)
                    t1 = time.perf_counter()
                    reference_dual(prob, bounds, args.epsilon)
                    t2 = time.perf_counter()
                    best, best_ref = min(best, t1 - t0), min(best_ref, t2 - t1)
                times.append(best)
                ref_times.append(best_ref)
                feasible += res.feasible
                kl_excess.append(res.kl - args.epsilon)
                paths[path(res)] += 1
            t, tr = np.array(times) * 1e3, np.array(ref_times) * 1e3
            top = ", ".join(f"{p} x{k}" for p, k in paths.most_common(3))
            print(f"{n:>6} {case:<16} {np.median(t):>7.2f} {np.percentile(t, 90):>7.2f} "
                  f"{np.median(tr):>7.2f} {np.median(t) / np.median(tr):>6.2f} "
                  f"{feasible:>4}/{len(problems):<4} {max(kl_excess):>10.1e}  {top}")


if __name__ == "__main__":
    main()
