"""``python -m creps_ros learn``: CREPS in the PyBullet rover simulator (or a built-in problem).

``--problem rover`` (default): the upper-level Gaussian over the 6 flipper-policy
parameters starts around flat flippers, which stall at the pallet face; each iteration
rolls out a batch of sampled policies in the simulator (a process pool), and CREPS moves
the distribution towards policies that cross the pallet while expected safety and the
joint-limit fraction stay above their bounds. Run size and initial policy: the ``demo:``
section of ``config/creps.yaml``; CREPS settings: its ``creps:`` section.

``--problem builtin``: the same learner on :class:`creps_ros.core.problems.SafeRegionProblem`
(six parameters, reward optimum in the unsafe region, non-convex safe region), seconds
instead of minutes, no simulator needed.

Both print one line per iteration (batch mean reward and safety — what new samples
achieve — and the update's expected reward and safety under the CREPS weights, its KL and
feasibility) and write the learning curves as a PNG, the history as JSON and the final
upper-level policy as JSON; the rover run also rolls out the final policy mean and writes
that rollout as JSON and as a contact sheet of frames.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.common.resources import config_path
from creps_ros.core.policies import initial_policy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, IterationRecord, run
from creps_ros.learning.creps_config import (
    EXECUTOR_KINDS,
    POLICY_KINDS,
    ConfigError,
    DemoConfig,
    LearningConfig,
    load_demo_config,
    load_learning_config,
)
from creps_ros.learning.plots import plot_learning_curves as plot_rows

PROBLEMS = ("rover", "builtin")

HEADER = (f"{'iter':>4} {'mean R':>8} {'mean safe':>9} {'E_p[R]':>8} {'E_p[safe]':>9} "
          f"{'E_p[lim]':>8} {'KL':>6} {'ESS':>6}  status")
#: Rover columns: rollouts that crossed (clear), stalled, were unsafe, or ran the whole
#: 30 s safely without either early stop (full), and the batch wall time.
ROVER_HEADER = (HEADER + f"{'':>6}{'clear':>6} {'stall':>6} {'unsafe':>6} {'full':>5} "
                f"{'batch':>7}")


def format_record(rec: IterationRecord) -> str:
    r = rec.result
    return (f"{rec.iteration:>4} {rec.mean_reward:>8.4f} {rec.mean_constraints[0]:>9.3f} "
            f"{r.expected_reward:>8.4f} {r.expected_constraints[0]:>9.3f} "
            f"{r.expected_constraints[1]:>8.3f} {r.kl:>6.3f} {r.effective_sample_size:>6.1f}  "
            f"{r.status}")


def plot_learning_curves(records: list[IterationRecord], bound: float, path: Path,
                         title: str | None = None) -> None:
    """Mean reward and mean safety per iteration, as the paper's Figs. 4-5."""
    plot_rows([r.as_dict() for r in records], bound, path, title)


def _settings(cfg: LearningConfig, n_samples: int | None) -> CrepsSettings:
    return dataclasses.replace(cfg.settings,
                               n_samples=n_samples or cfg.settings.n_samples)


def _fmt_vec(v: np.ndarray) -> str:
    return "[" + " ".join(f"{x:+.2f}" for x in np.asarray(v, dtype=float)) + "]"


# ---------------------------------------------------------------------- built-in problem


def run_builtin(args: argparse.Namespace, cfg: LearningConfig) -> int:
    """The original demo: CREPS on the 6-parameter safe-region problem (no simulator)."""
    n_iterations = args.iterations or cfg.n_iterations
    seed = cfg.seed if args.seed is None else args.seed
    kind = args.policy or cfg.policy
    settings = _settings(cfg, args.samples)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    eval_rng = np.random.default_rng(seed + 1)
    search = ConstrainedREPS(initial_policy(kind, np.zeros(problem.n_params),
                                            np.full(problem.n_params, 0.6)), settings, rng)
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


# ---------------------------------------------------------------------- rover simulator

#: One rollout of a batch: (omega, episode seed, simulator config). Everything the
#: outcome depends on travels with the task, so any executor gives the same results.
RoverTask = tuple[list[float], int, Any]


def rover_task(task: RoverTask) -> dict[str, Any]:
    """Run one rollout (in a pool worker); returns plain data so results pickle cheaply.

    PyBullet's C-level prints (one ``argv[0]=`` per world) go to /dev/null here: with a
    world per rollout they would interleave with the demo's table otherwise."""
    from creps_ros.sim.episode import rollout
    from creps_ros.sim.quiet import c_stdout_redirected

    omega, seed, cfg = task
    with c_stdout_redirected(to_stderr=False):
        res = rollout(np.asarray(omega, dtype=float), seed=seed, config=cfg)
    ev = res.first_unsafe
    return {
        "reward": float(res.reward),
        "constraints": [float(c) for c in res.constraints],
        "safe": bool(res.safe),
        "terminated": res.terminated,
        "unsafe_cause": None if ev is None else ev.cause,
        "wall_time": float(res.wall_time),
    }


def _progress_printer(label: str, total: int, t0: float) -> Callable[[int, int], None]:
    """Progress of a batch: overwritten in place on a terminal, every quarter otherwise
    (so a log file gets a few lines, not one per rollout)."""
    tty = sys.stdout.isatty()
    marks = sorted({max(1, round(total * q)) for q in (0.25, 0.5, 0.75)})

    def report(done: int, n: int) -> None:
        msg = f"  {label}: {done}/{n} rollouts, {time.perf_counter() - t0:5.1f} s"
        if tty:  # the finished batch clears its line: the table row takes its place
            sys.stdout.write("\r\033[K" + (msg if done < n else ""))
            sys.stdout.flush()
        elif marks and done >= marks[0] and done < n:  # counts may jump past a mark
            while marks and done >= marks[0]:
                marks.pop(0)
            print(msg, flush=True)

    return report


def _outcome_counts(outcomes: list[dict[str, Any]]) -> dict[str, int]:
    """clear / stall (safe, early stop; or screened at its first stall) / unsafe / other
    (ran the full 30 s, safe)."""
    c = Counter()
    for o in outcomes:
        if o.get("screened"):
            c["stall"] += 1
        elif not o["safe"]:
            c["unsafe"] += 1
        elif o["terminated"] in ("clear", "stall"):
            c[o["terminated"]] += 1
        else:
            c["full"] += 1
    return {k: int(c.get(k, 0)) for k in ("clear", "stall", "unsafe", "full")}


def _verdict_outcome(v: Any) -> dict[str, Any]:
    """A cautious verdict as one sample's outcome: unsafe if any variant was, otherwise how
    its worst variant ended; the wall time is the CPU time of its variant rollouts."""
    worst = min(v.results, key=lambda r: r.reward)
    ev = v.first_unsafe
    return {
        "reward": float(v.reward),
        "constraints": [1.0 if v.safe else 0.0, float(v.constraints[1])],
        "safe": bool(v.safe),
        "terminated": worst.terminated,
        "unsafe_cause": None if ev is None else ev.cause,
        "failing_variant": v.failing_variant,
        "variants_run": len(v.results),
        "screened": bool(v.screened),
        "wall_time": float(v.rollout_time),
    }


def run_rover(args: argparse.Namespace, cfg: LearningConfig, demo: DemoConfig) -> int:
    """CREPS on the simulated rover: batches in a process pool, curves and final rollout."""
    from creps_ros.cli.common import result_to_dict
    from creps_ros.sim.executors import make_executor
    from creps_ros.sim.obstacles import obstacle_config
    from creps_ros.sim.quiet import c_stdout_redirected

    t_start = time.perf_counter()
    obstacle = args.obstacle or demo.obstacle
    try:
        sim_cfg = obstacle_config(obstacle)
    except ValueError as exc:
        print(f"error: {exc}")
        return 2
    n_iterations = args.iterations or demo.n_iterations
    seed = demo.seed if args.seed is None else args.seed
    kind = args.policy or cfg.policy
    executor = args.executor or demo.executor
    workers = args.workers or demo.workers
    settings = _settings(cfg, args.samples or demo.n_samples)
    # Two independent streams from the seed: policy samples, and episode seeds (start pose).
    search = ConstrainedREPS(initial_policy(kind, demo.initial_mean, demo.initial_std), settings,
                             np.random.default_rng([seed, 0]))
    episode_rng = np.random.default_rng([seed, 1])
    min_safety = settings.min_expected[0]

    pool = "serial" if executor == "serial" else f"{workers} {executor} workers"
    judged = ("each sample judged over every cautious variant (worst case)" if args.cautious
              else "one nominal rollout per sample")
    print(f"CREPS ({kind} upper-level policy) in the rover simulator, obstacle {obstacle}, "
          f"{judged}: "
          f"{n_iterations} iterations x {settings.n_samples} rollouts ({pool}), epsilon "
          f"{settings.epsilon}, min expected (safety, within limits) {settings.min_expected}")
    print(f"initial policy: mean {_fmt_vec(demo.initial_mean)}  "
          f"std {_fmt_vec(demo.initial_std)}")
    print("omega = (front pitch gain, front height gain, front bias, "
          "rear pitch gain, rear height gain, rear bias)")
    print(ROVER_HEADER, flush=True)

    batches: list[dict[str, Any]] = []
    history: list[dict[str, Any]] = []

    with contextlib.ExitStack() as stack:
        if args.cautious:
            from creps_ros.safety.evaluator import CautiousEvaluator

            evaluator = stack.enter_context(CautiousEvaluator(
                obstacle=obstacle, executor=executor,
                workers=workers if executor != "serial" else None, seed=seed))
        else:
            ex = stack.enter_context(
                make_executor(executor, workers if executor != "serial" else None))

        def batch_rollout(omegas: np.ndarray, contexts: np.ndarray | None
                          ) -> tuple[np.ndarray, np.ndarray]:
            t0 = time.perf_counter()
            label = f"iteration {len(batches)}"
            report = _progress_printer(label, len(omegas) * (
                evaluator.n_variants if args.cautious else 1), t0)
            if args.cautious:
                with c_stdout_redirected(to_stderr=False):
                    rewards, cons = evaluator.evaluate_batch(omegas, progress=report)
                outcomes = [_verdict_outcome(v) for v in evaluator.last_verdicts]
                seeds = [-1] * len(omegas)
            else:
                seeds = episode_rng.integers(0, 2**31 - 1, size=len(omegas))
                tasks = [(om.tolist(), int(s), sim_cfg)
                         for om, s in zip(omegas, seeds, strict=True)]
                outcomes = ex.map(rover_task, tasks, progress=report)
                rewards = np.array([o["reward"] for o in outcomes])
                cons = np.array([o["constraints"] for o in outcomes])
            batches.append({"wall_time": time.perf_counter() - t0, "outcomes": outcomes,
                            "omegas": omegas.tolist(), "seeds": [int(s) for s in seeds]})
            return rewards, cons

        def report(rec: IterationRecord) -> None:
            b = batches[-1]
            counts = _outcome_counts(b["outcomes"])
            print(f"{format_record(rec):<{len(HEADER)}}{'':>6}{counts['clear']:>6} "
                  f"{counts['stall']:>6} {counts['unsafe']:>6} {counts['full']:>5} "
                  f"{b['wall_time']:>6.1f}s")
            mean = search.policy.mean()
            cov = getattr(search.policy, "cov", None)
            std = None if cov is None else np.sqrt(np.diag(cov))
            print(f"{'':>6}new mean {_fmt_vec(mean)}"
                  + ("" if std is None else f"  std {_fmt_vec(std)}"), flush=True)
            causes = Counter(o["unsafe_cause"] for o in b["outcomes"] if o["unsafe_cause"])
            entry = rec.as_dict()
            entry.update({
                "mean_within_limits": float(rec.mean_constraints[1]),
                "outcomes": counts, "unsafe_causes": dict(causes),
                "batch_wall_s": b["wall_time"],
                "policy_mean_after": mean.tolist(),
                "policy_std_after": None if std is None else std.tolist(),
                "samples": [{"omega": om, "seed": s, **o} for om, s, o in
                            zip(b["omegas"], b["seeds"], b["outcomes"], strict=True)],
            })
            history.append(entry)

        records = run(search, batch_rollout, n_iterations, callback=report)
    learn_s = time.perf_counter() - t_start

    plot = args.out / "learning_curve.png"
    plot_learning_curves(records, min_safety, plot,
                         title=f"CREPS on the simulated rover ({obstacle}), "
                               f"{settings.n_samples} rollouts per iteration")
    (args.out / "history.json").write_text(json.dumps(history, indent=1))
    search.policy.save(args.out / "policy.json")

    # The learned policy itself: one rollout of the final mean (episode seed 0).
    final_mean = np.asarray(search.policy.mean(), dtype=float)
    if args.no_render:
        from creps_ros.sim.episode import rollout

        with c_stdout_redirected():
            res = rollout(final_mean, seed=0, config=sim_cfg)
        sheet = None
    else:
        from creps_ros.sim.camera import render_rollout, save_png

        with c_stdout_redirected():
            frames, res = render_rollout(final_mean, seed=0, config=sim_cfg)
        sheet = args.out / "final_rollout.png"
        save_png(frames, str(sheet))
    final = {"policy": final_mean.tolist(), "obstacle": obstacle, "seed": 0,
             **result_to_dict(res)}
    (args.out / "final_rollout.json").write_text(json.dumps(final, indent=2))
    ev = res.first_unsafe
    print(f"final policy mean {_fmt_vec(final_mean)}")
    print(f"  rollout (seed 0): reward {res.reward:.3f}, distance {res.distance:.2f} m, "
          f"safe {res.safe}"
          + ("" if ev is None else f" (first unsafe: {ev.cause} at {ev.time:.2f} s, "
                                   f"value {ev.value:.1f})")
          + f", within limits {res.constraints[1]:.3f}, ended {res.terminated or 'full 30 s'}, "
            f"peak tilt {res.peaks.get('tilt_deg', 0.0):.1f} deg, "
            f"peak hit {res.peaks.get('hit', 0.0):.1f} m/s^2")
    written = [plot, args.out / "history.json", args.out / "policy.json",
               args.out / "final_rollout.json"] + ([sheet] if sheet else [])
    print("wrote " + ", ".join(str(p) for p in written))
    print(f"learning {learn_s:.0f} s, total {time.perf_counter() - t_start:.0f} s")
    return 0


# ---------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="creps_ros learn", description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=PROBLEMS, default="rover",
                        help="rover: learn in the PyBullet simulator (default); "
                             "builtin: the 6-parameter safe-region problem (seconds)")
    parser.add_argument("--config", type=Path, default=None,
                        help="learning settings (default: the package's config/creps.yaml)")
    parser.add_argument("--out", type=Path, default=Path("out/learn"))
    parser.add_argument("--iterations", type=int,
                        help="override demo.n_iterations (rover) / creps.n_iterations (builtin)")
    parser.add_argument("--samples", type=int,
                        help="override demo.n_samples (rover) / creps.n_samples (builtin)")
    parser.add_argument("--policy", choices=POLICY_KINDS, help="override creps.policy")
    parser.add_argument("--seed", type=int,
                        help="override demo.seed (rover) / creps.seed (builtin)")
    parser.add_argument("--executor", choices=EXECUTOR_KINDS,
                        help="rover: override demo.executor")
    parser.add_argument("--workers", type=int, help="rover: override demo.workers")
    parser.add_argument("--obstacle", help="rover: override demo.obstacle (a preset name)")
    parser.add_argument("--no-render", action="store_true",
                        help="rover: skip the contact sheet of the final rollout")
    parser.add_argument("--cautious", action="store_true",
                        help="rover: judge every sample in the cautious simulator (all "
                             "variants, the worst case), as the learner's simulation phase "
                             "does, instead of one nominal rollout")
    args = parser.parse_args(argv)
    for name in ("iterations", "samples", "workers"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")

    path = args.config or config_path("creps.yaml")
    try:
        cfg = load_learning_config(path)
        demo = load_demo_config(path) if args.problem == "rover" else None
    except (ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}")
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    if demo is None:
        return run_builtin(args, cfg)
    return run_rover(args, cfg, demo)


if __name__ == "__main__":
    raise SystemExit(main())
