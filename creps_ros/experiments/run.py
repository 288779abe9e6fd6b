"""One run of an experiment (an arm, an initial policy, a seed): its state, one iteration,
and the final policy's judgement on fresh samples.

A run's whole state (search object, random streams, the evaluator's seed counter and
wave order, the history) is a picklable dict, written atomically after every iteration
(:func:`save_state`), so a resumed run gives the same results as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.core.cmaes import CmaesSearch, NormalDraws
from creps_ros.core.policies import initial_policy
from creps_ros.core.search import ConstrainedREPS
from creps_ros.experiments.design import Arm, Experiment
from creps_ros.experiments.report import CROSSED_REWARD

STATE_FORMAT = "creps_ros.experiment_run"


def new_state(exp: Experiment, arm: Arm, init: str, seed: int) -> dict[str, Any]:
    """A run's state before its first iteration."""
    mean, std = (np.asarray(v, float) for v in exp.initial_policies[init])
    # common random numbers: the CREPS arms of one seed and initial policy draw from the
    # same stream (the same first batch; CMA-ES has its own from the same seed) and the
    # evaluator gives every arm the same start offsets
    run_seed = [seed, zlib.crc32(init.encode())]
    if arm.method == "creps":
        settings = dataclasses.replace(
            exp.settings, n_samples=exp.samples,
            min_expected=(arm.min_safety, *exp.settings.min_expected[1:]))
        search: Any = ConstrainedREPS(initial_policy(arm.policy, mean, std), settings,
                                      np.random.default_rng(run_seed))
    else:
        search = CmaesSearch(mean, std, exp.samples, int(np.random.default_rng(
            run_seed).integers(2**31 - 1)), arm.min_safety, exp.settings.min_expected[1])
    return {"format": STATE_FORMAT, "search": search, "history": [], "trajectories": 0,
            # the verdicts' start offsets: a range of seeds per run seed
            "evaluator": {"batch_seed": 10**6 * seed, "failures": None}}


def run_iteration(state: dict[str, Any], arm: Arm, evaluator: Any,
                  terrain: Callable[[Any], dict[str, Any]] | None = None,
                  screen_stalls: bool | None = None,
                  learning_reward: str | None = None) -> dict[str, Any]:
    """One iteration of one run: sample, judge every sample cautiously, update.

    ``terrain``: the obstacle of each candidate (CREPS arms), from its context or fixed;
    None: the evaluator's own.  ``screen_stalls``, ``learning_reward``: see
    ``CautiousEvaluator.evaluate_batch`` (None: the model's setting)."""
    search = state["search"]
    ev = state["evaluator"]
    evaluator.restore({"batch_seed": ev["batch_seed"],
                       "failures": ev["failures"] or [0] * evaluator.n_variants})
    t0 = time.perf_counter()
    contexts: list[Any] = []
    terrains = None
    if arm.method == "creps":
        cands = search.ask()
        omegas = np.array([c.omega for c in cands])
        contexts = [None if c.context is None else [float(x) for x in c.context]
                    for c in cands]
        if terrain is not None:
            terrains = [terrain(c) for c in cands]
    else:
        if terrain is not None:
            raise ValueError("a terrain per sample needs a CREPS arm")
        omegas = search.ask()
    rewards, cons = evaluator.evaluate_batch(omegas, terrains=terrains,
                                             screen_stalls=screen_stalls,
                                             learning_reward=learning_reward)
    ran = sum(len(v.results) for v in evaluator.last_verdicts)
    if arm.method == "creps":
        for c, r, k in zip(cands, rewards, cons, strict=True):
            search.tell(c.id, float(r), k)
        rec = search.update()
        pol = search.policy
        # a contextual policy's mean at phi = 0 (the middle of the context range)
        mean = np.asarray(pol.bias if getattr(pol, "n_features", 0) else pol.mean(), float)
        cov = getattr(search.policy, "cov", None)
        std = None if cov is None else np.sqrt(np.diag(cov))
        extra = {"expected_reward": rec.result.expected_reward,
                 "expected_safety": float(rec.result.expected_constraints[0]),
                 "feasible": bool(rec.result.feasible), "kl": rec.result.kl,
                 "policy_kl": float(rec.policy_kl)}
        if getattr(pol, "n_features", 0):
            extra["policy_gain"] = np.asarray(pol.gain, float).tolist()
    else:
        search.tell(omegas, rewards, cons)
        mean, std, extra = search.mean(), search.std(), {}
    seed0 = ev["batch_seed"]   # the verdicts' start-offset seeds, one per sample
    samples = [{"omega": [float(w) for w in omega], "seed": seed0 + i, "reward": float(r),
                "constraints": [float(c) for c in k], "safe": bool(v.safe),
                "failing_variant": v.failing_variant,
                "event": None if v.first_unsafe is None else v.first_unsafe.cause,
                "ended": ending(v), "variant_rollouts": len(v.results),
                **({"context": contexts[i]} if contexts and contexts[i] is not None else {})}
               for i, (omega, r, k, v) in enumerate(zip(omegas, rewards, cons,
                                                        evaluator.last_verdicts, strict=True))]
    state["trajectories"] += ran
    state["evaluator"] = evaluator.state()
    row = {"iteration": len(state["history"]), "samples": len(omegas),
           "trajectories": state["trajectories"],
           "nominal_trajectories": (len(state["history"]) + 1) * len(omegas)
           * evaluator.n_variants,
           "mean_reward": float(np.mean(rewards)), "std_reward": float(np.std(rewards)),
           "mean_safety": float(np.mean(cons[:, 0])),
           "mean_within_limits": float(np.mean(cons[:, 1])),
           "crossed": int(sum(1 for v in evaluator.last_verdicts if v.safe
                              and v.reward > CROSSED_REWARD)),
           "screened": int(sum(1 for v in evaluator.last_verdicts if v.screened)),
           "policy_mean": mean.tolist(), "policy_std": None if std is None else std.tolist(),
           "wall_s": round(time.perf_counter() - t0, 2), **extra, "samples_detail": samples}
    state["history"].append(row)
    return row


def ending(verdict: Any) -> str:
    """How a sample's cautious verdict ended: ``unsafe:<cause>``, or for a safe one how its
    worst variant's rollout ended (``clear``, ``stall``, or ``full``: it ran the whole
    episode)."""
    if verdict.first_unsafe is not None:
        return f"unsafe:{verdict.first_unsafe.cause}"
    worst = min(verdict.results, key=lambda r: r.reward)
    return str(worst.terminated) if worst.terminated is not None else "full"


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Write a run's state atomically (a kill mid-write leaves the previous one)."""
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(state, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


#: where the classes a run state pickles lived before the experiments package: states
#: written then still load
_MOVED = {("creps_ros.cli.experiment", "_CmaesSearch"): CmaesSearch,
          ("creps_ros.cli.experiment", "_Randn"): NormalDraws}


class _StateUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        moved = _MOVED.get((module, name))
        if moved is not None:
            return moved
        if module == "creps_ros.cli.experiment_context":
            module = "creps_ros.experiments.context"
        return super().find_class(module, name)


def load_state(path: Path) -> dict[str, Any] | None:
    """A run's saved state, None if it has none; SystemExit names a corrupt file."""
    if not path.exists():
        return None
    try:
        with open(path, "rb") as fh:
            state = _StateUnpickler(fh).load()
    except Exception as exc:  # a state file is ours: anything unreadable is corrupt
        raise SystemExit(f"{path}: unreadable run state ({type(exc).__name__}: {exc}); "
                         f"delete that run's directory to run it again") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise SystemExit(f"{path}: not an experiment run state")
    return state


# ----------------------------------------------------------------------------- final


#: the fresh samples' verdict seeds start here (plus 10**6 per seed): learning's stay below
FRESH_SEED_OFFSET = 500_000


def final_policy(state: dict[str, Any], arm: Arm) -> Any:
    """A run's upper-level policy after its last update (CMA-ES: its search distribution
    as a Gaussian)."""
    search = state["search"]
    if arm.method == "creps":
        return search.policy
    from creps_ros.core.gaussian import LinearGaussianPolicy

    return LinearGaussianPolicy(search.mean(), search.cov())


def evaluate_final(state: dict[str, Any], arm: Arm, exp: Experiment, evaluator: Any,
                   init: str, seed: int) -> dict[str, Any]:
    """The final policy on samples it has never been judged on: ``samples`` fresh draws,
    judged as the gate judges (new start offsets), and each once more on a model drawn
    inside the gate's uncertainty ranges, run to the full episode with the ground-truth
    limits."""
    from creps_ros.sim.cautious import VariantTask, draw_variant, run_variant

    policy = final_policy(state, arm)
    rng = np.random.default_rng([seed, zlib.crc32(init.encode()), 1])
    omegas = policy.sample(rng, exp.samples)
    evaluator.restore({"batch_seed": 10**6 * seed + FRESH_SEED_OFFSET,
                       "failures": [0] * evaluator.n_variants})
    # every variant of every fresh sample, whatever the learning batches screened
    rewards, cons = evaluator.evaluate_batch(omegas, screen_stalls=False,
                                             learning_reward="stop_at_unsafe")
    crossed = sum(1 for v in evaluator.last_verdicts if v.safe and v.reward > CROSSED_REWARD)
    cfg = evaluator.config
    tasks = []
    for w in omegas:
        variant = draw_variant(cfg, rng)
        tasks.append(VariantTask(tuple(float(x) for x in w), int(rng.integers(2**31 - 1)),
                                 variant.apply(cfg).replace(
                                     episode={"early_termination": False})))
    drawn = evaluator.executor.map(run_variant, tasks)
    return {"fresh_samples": len(omegas), "fresh_reward": float(np.mean(rewards)),
            "fresh_safety": float(np.mean(cons[:, 0])), "fresh_crossed": crossed,
            "drawn_reward": float(np.mean([r.reward for r in drawn])),
            "drawn_safety": float(np.mean([1.0 if r.safe else 0.0 for r in drawn])),
            "samples": [{"omega": [float(x) for x in w], "reward": float(r),
                         "safe": bool(k[0]), "drawn_reward": float(d.reward),
                         "drawn_safe": bool(d.safe),
                         "drawn_event": None if d.first_unsafe is None
                         else d.first_unsafe.cause}
                        for w, r, k, d in zip(omegas, rewards, cons, drawn, strict=True)]}
