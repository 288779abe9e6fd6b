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
from creps_ros.core.importance import ImportanceSamplingPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, IterationRecord, run
from creps_ros.core.settings_io import POLICY_KINDS, ConfigError, load_learning_config
from creps_ros.resources import config_path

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
    parser.add_argument("--config", type=Path, default=None,
                        help="learning settings (default: the package's config/creps.yaml)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--iterations", type=int, help="override creps.n_iterations")
    parser.add_argument("--samples", type=int, help="override creps.n_samples")
    parser.add_argument("--policy", choices=POLICY_KINDS, help="override creps.policy")
    parser.add_argument("--seed", type=int, help="override creps.seed")
    args = parser.parse_args(argv)

    try:
        cfg = load_learning_config(args.config or config_path("creps.yaml"))
    except (ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}")
        return 2
    n_iterations = args.iterations or cfg.n_iterations
    seed = cfg.seed if args.seed is None else args.seed
    kind = args.policy or cfg.policy
    base = cfg.settings
    settings = CrepsSettings(epsilon=base.epsilon, min_expected=base.min_expected,
                             n_samples=args.samples or base.n_samples,
                             reuse_batches=base.reuse_batches, solver=base.solver)
    args.out.mkdir(parents=True, exist_ok=True)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    eval_rng = np.random.default_rng(seed + 1)
    mean0, cov0 = np.zeros(problem.n_params), 0.6**2 * np.eye(problem.n_params)
    if kind == "gaussian":
        policy = LinearGaussianPolicy(mean0, cov0)
    else:
        policy = ImportanceSamplingPolicy.from_gaussian(mean0, cov0)
    search = ConstrainedREPS(policy, settings, rng)
    min_safety = settings.min_expected[0]

    print(f"CREPS ({kind} upper-level policy) on the built-in 6-parameter safe-region problem: "
          f"{n_iterations} iterations x {settings.n_samples} samples, epsilon "
          f"{settings.epsilon}, min expected (safety, within limits) {settings.min_expected}")
    print(HEADER)

    def progress(rec: IterationRecord) -> None:
        print(format_record(rec), flush=True)

    records = run(search, lambda om, ctx: problem.evaluate(om, ctx, eval_rng), n_iterations,
                  callback=progress)
    # what the final policy does on fresh samples
    final = search.policy.sample(np.random.default_rng(seed + 2), n=2000)
    final_r, final_c = problem.evaluate(final, None, np.random.default_rng(seed + 3))
    print(f"final policy, 2000 fresh samples: mean reward {final_r.mean():.4f}, "
          f"mean safety {final_c[:, 0].mean():.3f}, within limits {final_c[:, 1].mean():.3f}")

    plot = args.out / "learning_curve.png"
    plot_learning_curves(records, min_safety, plot)
    (args.out / "history.json").write_text(json.dumps([r.as_dict() for r in records], indent=1))
    search.policy.save(args.out / "policy.json")
    print(f"wrote {plot}, {args.out / 'history.json'}, {args.out / 'policy.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
