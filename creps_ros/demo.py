"""``make demo``: a CREPS learning run on a built-in constrained problem.

Prints one line per iteration (batch mean reward and safety — what new samples
achieve — and the update's expected reward and safety under the CREPS weights,
its KL and feasibility) and writes the learning curves as a PNG, the history
as JSON and the final upper-level policy as JSON.

The built-in problem (:class:`creps_ros.core.problems.SafeRegionProblem`) has six
parameters like the flipper policy, its reward optimum in the unsafe region and a
non-convex safe region; the rover simulator replaces it in a later release.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, IterationRecord, run

HEADER = (f"{'iter':>4} {'mean R':>8} {'mean safe':>9} {'E_p[R]':>8} {'E_p[safe]':>9} "
          f"{'E_p[lim]':>8} {'KL':>6} {'ESS':>6}  status")


def format_record(rec: IterationRecord) -> str:
    r = rec.result
    return (f"{rec.iteration:>4} {rec.mean_reward:>8.4f} {rec.mean_constraints[0]:>9.3f} "
            f"{r.expected_reward:>8.4f} {r.expected_constraints[0]:>9.3f} "
            f"{r.expected_constraints[1]:>8.3f} {r.kl:>6.3f} {r.effective_sample_size:>6.1f}  "
            f"{r.status}")


def plot_learning_curves(records: list[IterationRecord], bound: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r.iteration for r in records]
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 4))
    ax_r.plot(it, [r.mean_reward for r in records], "o-", label="batch mean")
    ax_r.plot(it, [r.result.expected_reward for r in records], "s--", label="CREPS-weighted")
    ax_r.set(xlabel="iteration", ylabel="reward", title="Mean reward")
    ax_r.legend()
    ax_s.plot(it, [r.mean_constraints[0] for r in records], "o-", label="batch mean")
    ax_s.plot(it, [r.result.expected_constraints[0] for r in records], "s--",
              label="CREPS-weighted")
    ax_s.axhline(bound, color="k", lw=0.8, ls=":", label=f"bound {bound:g}")
    for r in records:
        if not r.result.feasible:
            ax_s.axvspan(r.iteration - 0.4, r.iteration + 0.4, color="0.9", lw=0)
    ax_s.set(xlabel="iteration (grey: infeasible update)", ylabel="safety", ylim=(-0.02, 1.02),
             title="Mean safety")
    ax_s.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="creps_ros demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--iterations", type=int, default=15)
    parser.add_argument("--samples", type=int, default=150)
    parser.add_argument("--epsilon", type=float, default=0.5)
    parser.add_argument("--min-safety", type=float, default=0.8)
    parser.add_argument("--min-within-limits", type=float, default=0.9)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(args.seed)
    eval_rng = np.random.default_rng(args.seed + 1)
    policy = LinearGaussianPolicy(np.zeros(problem.n_params), 0.6**2 * np.eye(problem.n_params))
    settings = CrepsSettings(epsilon=args.epsilon,
                             min_expected=(args.min_safety, args.min_within_limits),
                             n_samples=args.samples)
    search = ConstrainedREPS(policy, settings, rng)

    print(f"CREPS on the built-in 6-parameter safe-region problem: {args.iterations} iterations "
          f"x {args.samples} samples, epsilon {args.epsilon}, min expected safety "
          f"{args.min_safety}, min within limits {args.min_within_limits}")
    print(HEADER)

    def progress(rec: IterationRecord) -> None:
        print(format_record(rec), flush=True)

    records = run(search, lambda om, ctx: problem.evaluate(om, ctx, eval_rng), args.iterations,
                  callback=progress)
    # what the final policy does on fresh samples
    final = search.policy.sample(np.random.default_rng(args.seed + 2), n=2000)
    final_r, final_c = problem.evaluate(final, None, np.random.default_rng(args.seed + 3))
    print(f"final policy, 2000 fresh samples: mean reward {final_r.mean():.4f}, "
          f"mean safety {final_c[:, 0].mean():.3f}, within limits {final_c[:, 1].mean():.3f}")

    plot = args.out / "learning_curve.png"
    plot_learning_curves(records, args.min_safety, plot)
    (args.out / "history.json").write_text(json.dumps([r.as_dict() for r in records], indent=1))
    search.policy.save(args.out / "policy.json")
    print(f"wrote {plot}, {args.out / 'history.json'}, {args.out / 'policy.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
