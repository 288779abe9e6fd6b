"""An experiment from start to report: every run of the design in turn (resumed where its
state says), the contextual part, the motion comparison, and the report after every
iteration; or the report alone from saved states.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from creps_ros.common.fileio import atomic_write_text
from creps_ros.core.search import CrepsSettings
from creps_ros.experiments.context import run_context, write_context_report
from creps_ros.experiments.design import Arm, Experiment
from creps_ros.experiments.fig6 import ROLLOUTS as FIG6_ROLLOUTS
from creps_ros.experiments.fig6 import make_fig6
from creps_ros.experiments.report import SAFE_ENOUGH, run_name, write_report
from creps_ros.experiments.run import (
    evaluate_final,
    final_policy,
    load_state,
    new_state,
    run_iteration,
    save_state,
)


def run_motion(out: Path, exp: Experiment, runs: dict, rollouts: int,
               executor: Any | None) -> list[dict[str, Any]]:
    """The motion of each arm's final policies and of the climbing reference in the
    nominal model (the table of the report's Fig. 6 section, claim 5); writes
    ``motion.json``."""
    from creps_ros.sim.config import load_config
    from creps_ros.sim.motion import sample_motion
    from creps_ros.sim.references import CLIMB

    cfg = load_config()
    samples = [sample_motion("climbing reference", [CLIMB], rollouts, cfg, executor=executor)]
    for arm in exp.arms:
        for init in exp.initial_policies:
            finals = [runs[(arm.name, init, s)][-1]["policy_mean"] for s in range(exp.seeds)
                      if runs.get((arm.name, init, s))]
            if finals:
                samples.append(sample_motion(f"{arm.name}/{init}", finals, rollouts, cfg,
                                             executor=executor))
    rows = [{"policy": m.name, "omegas": [list(w) for w in m.omegas], "rollouts": m.rollouts,
             "safe": m.safe, "crossed": m.crossed, "mean_reward": m.mean_reward,
             **m.figures()} for m in samples]
    atomic_write_text(out / "motion.json", json.dumps(
        {"model": "nominal (config/sim.yaml), exact height, early termination",
         "hit_limit": cfg.safety.hit_limit, "rows": rows}, indent=1))
    return rows


# ----------------------------------------------------------------------------- main


def run_experiment(out: Path, exp: Experiment, executor: str = "process", workers: int = 2,
                   ray_address: str | None = None, context: bool = True, motion: int = 10,
                   compare: Path | None = None) -> int:
    """Run (or resume) every run of ``exp`` into ``out``; the exit status (2: ``out`` holds
    another experiment)."""
    from creps_ros.safety.evaluator import CautiousEvaluator
    from creps_ros.sim.quiet import c_stdout_redirected

    evaluator = CautiousEvaluator(executor=executor, workers=workers,
                                  ray_address=ray_address)
    out.mkdir(parents=True, exist_ok=True)
    key_path = out / "experiment.json"
    stored = json.loads(key_path.read_text(encoding="utf-8")) if key_path.exists() else None
    grown = exp if stored is None else with_stored_arms(stored, exp)
    if grown is None or (stored is not None and not same_key(
            stored, grown.key(evaluator.model_id))):
        evaluator.close()
        print(f"error: {out} holds another experiment (profile, an arm's definition, CREPS "
              f"settings or simulator model differ); use another --out", file=sys.stderr)
        return 2
    if grown.arms != exp.arms:
        added = [a.name for a in grown.arms if a not in exp.arms]
        print(f"{out} also holds the arms {added}: they are part of this experiment, "
              f"and of its report", flush=True)
    exp = grown
    atomic_write_text(key_path, json.dumps(exp.key(evaluator.model_id), indent=1))
    context_key = out / "context" / "experiment.json"
    if exp.context is not None and context and context_key.exists() and not \
            exp.context.matches(json.loads(context_key.read_text(encoding="utf-8")),
                                evaluator.model_id):
        evaluator.close()
        print(f"error: {out / 'context'} holds another contextual design or simulator "
              f"model; use another --out or --no-context", file=sys.stderr)
        return 2

    t_start = time.perf_counter()
    runs: dict[tuple[str, str, int], list[dict]] = {}
    finals: dict[tuple[str, str, int], dict[str, Any]] = {}
    print(f"experiment {exp.profile}: arms {[a.name for a in exp.arms]}, initial policies "
          f"{list(exp.initial_policies)}, {exp.seeds} seed(s), {exp.iterations} x "
          f"{exp.samples} cautious samples per run; results in {out}", flush=True)
    with evaluator:
        plan = [(arm, init, s) for s in range(exp.seeds) for arm in exp.arms
                for init in exp.initial_policies]
        for arm, init, s in plan:
            run_dir = out / arm.name / init / f"seed{s}"
            run_dir.mkdir(parents=True, exist_ok=True)
            state = load_state(run_dir / "state.pkl") or new_state(exp, arm, init, s)
            runs[(arm.name, init, s)] = state["history"]
            while len(state["history"]) < exp.iterations:
                with c_stdout_redirected(to_stderr=False):
                    row = run_iteration(state, arm, evaluator,
                                        screen_stalls=exp.screen_stalls,
                                        learning_reward=exp.learning_reward)
                save_state(run_dir / "state.pkl", state)
                runs[(arm.name, init, s)] = state["history"]
                print(f"  {arm.name:<11} {init:<10} seed {s} it {row['iteration']:>2}: "
                      f"mean reward {row['mean_reward']:.3f}, safety "
                      f"{row['mean_safety']:.2f}, crossed {row['crossed']}/{row['samples']}, "
                      f"{row['trajectories']} trajectories, {row['wall_s']:.0f} s",
                      flush=True)
                write_report(out, exp, runs, finals, time.perf_counter() - t_start, compare)
            key = (arm.name, init, s)
            if "final" not in state:
                with c_stdout_redirected(to_stderr=False):
                    state["final"] = evaluate_final(state, arm, exp, evaluator, init, s)
                save_state(run_dir / "state.pkl", state)
                f = state["final"]
                print(f"  {arm.name:<11} {init:<10} seed {s} final policy: fresh reward "
                      f"{f['fresh_reward']:.3f}, safety {f['fresh_safety']:.2f}; on drawn "
                      f"models {f['drawn_reward']:.3f}, {f['drawn_safety']:.2f}", flush=True)
            policy_file = out / "policies" / f"{run_name(key)}.json"
            policy_file.parent.mkdir(exist_ok=True)
            final_policy(state, arm).save(policy_file)
            finals[key] = {**state["final"], "policy": str(policy_file.relative_to(out))}
            write_report(out, exp, runs, finals, time.perf_counter() - t_start, compare)
        if exp.context is not None and context:
            run_context(out, exp, evaluator, lambda: write_report(
                out, exp, runs, finals, time.perf_counter() - t_start, compare))
    if motion:
        from creps_ros.sim.executors import make_executor

        print(f"motion of the final policies: {motion} rollouts each", flush=True)
        with make_executor(executor, workers, ray_address) as ex:
            run_motion(out, exp, runs, motion, ex)
            make_fig6(out, finals, SAFE_ENOUGH, motion, ex)
    write_report(out, exp, runs, finals, time.perf_counter() - t_start, compare)
    print((out / "summary.md").read_text(encoding="utf-8"))
    return 0


def with_stored_arms(stored: dict[str, Any], exp: Experiment) -> Experiment | None:
    """``exp`` with the arms a directory's key ``stored`` already holds: those first, in
    their order, then the ones ``exp`` adds. An experiment directory grows by arms as it
    does by seeds, as each run depends on its arm, initial policy and seed alone. None if
    an arm of ``exp`` is defined otherwise than the stored arm of that name."""
    try:
        held = tuple(Arm(**a) for a in stored.get("arms", ()))
    except TypeError:
        return None
    names = {a.name: a for a in held}
    if any(names.get(a.name, a) != a for a in exp.arms):
        return None
    return dataclasses.replace(exp, arms=held + tuple(a for a in exp.arms
                                                      if a.name not in names))


def same_key(stored: dict[str, Any], current: dict[str, Any]) -> bool:
    """Whether a run may continue in the directory whose key is ``stored``: the same
    design as ``current`` (:func:`same_design`; ``current``'s arms may go on past the
    stored ones, see :func:`with_stored_arms`) and the same simulator model."""
    held = current["arms"][:len(stored.get("arms", ()))]
    return stored.get("model") == current.get("model") and same_design(
        stored, {**current, "arms": held})


def same_design(stored: dict[str, Any], current: dict[str, Any]) -> bool:
    """Whether a directory's key describes this experiment, the simulator model aside (a
    report reads the runs, it does not continue them). A CREPS setting the stored key
    lacks was added to the code after those runs; it matches if this experiment keeps it
    at its default, which is what those runs did."""
    defaults = json.loads(json.dumps(dataclasses.asdict(CrepsSettings()), default=str))
    now = {k: v for k, v in current.items() if k != "model"}
    then = {k: v for k, v in stored.items() if k != "model"}
    if "settings" in now and isinstance(then.get("settings"), dict):
        added = set(now["settings"]) - set(then["settings"])
        if any(now["settings"][k] != defaults.get(k) for k in added):
            return False
        now["settings"] = {k: v for k, v in now["settings"].items() if k not in added}
    return now == then


def report_only(out: Path, exp: Experiment, fig6_rollouts: int = FIG6_ROLLOUTS,
                compare: Path | None = None) -> int:
    """Rewrite the report from the states the runs saved (none is changed), with the
    motion comparison and Fig. 6 rolled out again from the final policies
    (``fig6_rollouts`` rollouts per policy, serially; 0: both left as they are);
    ``compare``: another experiment directory whose claims the report sets beside
    these."""
    key_path = out / "experiment.json"
    if not key_path.exists():
        print(f"error: {out} holds no experiment", file=sys.stderr)
        return 2
    key = json.loads(key_path.read_text(encoding="utf-8"))
    grown = with_stored_arms(key, exp)
    if grown is not None:     # the report covers the arms the directory holds
        exp = dataclasses.replace(grown, arms=grown.arms[:len(key.get("arms", ()))])
    if grown is None or not same_design(key, exp.key("")):
        print(f"error: {out} holds another experiment (profile, arms or CREPS settings "
              f"differ)", file=sys.stderr)
        return 2
    runs: dict[tuple[str, str, int], list[dict]] = {}
    finals: dict[tuple[str, str, int], dict[str, Any]] = {}
    for s in range(exp.seeds):
        for arm in exp.arms:
            for init in exp.initial_policies:
                state = load_state(out / arm.name / init / f"seed{s}" / "state.pkl")
                if state is None:
                    continue
                runs[(arm.name, init, s)] = state["history"]
                if "final" in state:
                    policy = Path("policies") / f"{run_name((arm.name, init, s))}.json"
                    finals[(arm.name, init, s)] = {**state["final"], "policy": str(policy)}
    context_key = out / "context" / "experiment.json"
    if exp.context is not None and context_key.exists():
        if not exp.context.matches(json.loads(context_key.read_text(encoding="utf-8")), None):
            print(f"error: {out / 'context'} holds another contextual design",
                  file=sys.stderr)
            return 2
        write_context_report(out, exp)
    if fig6_rollouts:
        from creps_ros.sim.quiet import c_stdout_redirected

        with c_stdout_redirected(to_stderr=False):
            if len(finals) == len(exp.arms) * len(exp.initial_policies) * exp.seeds:
                run_motion(out, exp, runs, fig6_rollouts, None)
            make_fig6(out, finals, SAFE_ENOUGH, fig6_rollouts)
    write_report(out, exp, runs, finals, None, compare)
    print((out / "summary.md").read_text(encoding="utf-8"))
    return 0

