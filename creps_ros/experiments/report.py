"""The experiment's report: ``summary.json``, ``report.md``, Figs. 4-5 and the histories,
every number re-derived from the runs' histories and final evaluations (Fig. 6's caption
from ``fig6.json``, :mod:`creps_ros.experiments.fig6`).

``runs`` maps (arm, initial policy, seed) to the run's history (one row per iteration, its
samples in ``samples_detail``); ``finals`` maps the same keys to the final evaluation of a
finished run (:func:`creps_ros.experiments.run.evaluate_final`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.common.fileio import atomic_write_text
from creps_ros.common.provenance import commit, machine
from creps_ros.experiments.fig6 import DATA as FIG6_DATA
from creps_ros.experiments.fig6 import FIGURE as FIG6_FIGURE
from creps_ros.experiments.fig6 import caption

RunKey = tuple[str, str, int]

#: the safety claim 1 asks of a final policy's fresh samples
SAFE_ENOUGH = 0.8
#: a run has "converged" at the first iteration k from which every batch's mean reward is
#: at least CONVERGED_REWARD (an absolute level: most samples cross; a stall at the face
#: earns ~0.05, a crossing ~0.96) and no later batch beats batch k's by more than PLATEAU
#: (no longer rising), with at least PLATEAU_BATCHES batches from k on: a run still rising
#: at its last iteration, or one that never crossed, has not converged
CONVERGED_REWARD = 0.7
PLATEAU = 0.05
PLATEAU_BATCHES = 2
#: a safe sample with a worst-case reward above this crossed the pallet in every variant
#: (a crossing earns ~0.96-0.99, a stall at the face ~0.05)
CROSSED_REWARD = 0.5


def run_name(key: RunKey) -> str:
    arm, init, seed = key
    return f"{arm}_{init}_seed{seed}"


def _unsafe(row: Mapping[str, Any]) -> int:
    detail = row.get("samples_detail")
    if detail is not None:
        return sum(1 for s in detail if not s["safe"])
    return round(row["samples"] * (1.0 - row["mean_safety"]))


def converged_at(history: list[dict]) -> dict[str, Any] | None:
    """The iteration the run converged at (the rule of CONVERGED_REWARD, PLATEAU and
    PLATEAU_BATCHES), with the trajectories until then: nominal (samples x variants, as the
    paper counts them) and run (the variant rollouts actually run); None: not converged."""
    rewards = [float(r["mean_reward"]) for r in history]
    for k in range(len(rewards) - PLATEAU_BATCHES + 1):
        rest = rewards[k:]
        if min(rest) >= CONVERGED_REWARD and max(rest) <= rewards[k] + PLATEAU:
            r = history[k]
            return {"iteration": r["iteration"], "trajectories": r["nominal_trajectories"],
                    "trajectories_run": r["trajectories"]}
    return None


def run_entry(key: RunKey, history: list[dict], final: Mapping[str, Any] | None
              ) -> dict[str, Any]:
    """One run in summary.json's terms."""
    arm, init, seed = key
    rows = [{k: r.get(k) for k in ("mean_reward", "mean_safety", "expected_reward",
                                   "expected_safety", "feasible", "kl", "policy_kl")}
            | {"rollouts": r["trajectories"], "samples": r["samples"]} for r in history]
    entry: dict[str, Any] = {
        "arm": arm, "init": init, "seed": seed, "iterations": rows,
        "unsafe_rollouts": sum(_unsafe(r) for r in history),
        "rollouts": history[-1]["trajectories"] if history else 0,
        "samples": sum(r["samples"] for r in history),
        "wall_s": round(sum(r["wall_s"] for r in history), 1),
        "converged": converged_at(history),
        "final": None}
    if final is not None:
        entry["final"] = {k: final[k] for k in (
            "policy", "fresh_samples", "fresh_reward", "fresh_safety", "fresh_crossed",
            "drawn_reward", "drawn_safety")}
    return entry


def _mean_sd(values: list[float]) -> tuple[float, float, float]:
    """Mean, sample standard deviation (ddof 1) and the half-width of the mean's 95%
    Student-t interval over the seeds (nan where fewer than two values)."""
    from scipy import stats

    n = len(values)
    if n == 0:
        return (float("nan"),) * 3
    if n == 1:
        return float(values[0]), float("nan"), float("nan")
    sd = float(np.std(values, ddof=1))
    return float(np.mean(values)), sd, float(stats.t.ppf(0.975, n - 1) * sd / np.sqrt(n))


def aggregate(exp: Any, entries: list[dict]) -> dict[str, dict[str, Any]]:
    """Per arm and initial policy: the runs' figures, mean and spread over the seeds."""
    out: dict[str, dict[str, Any]] = {}
    for arm in exp.arms:
        for init in exp.initial_policies:
            es = [e for e in entries if e["arm"] == arm.name and e["init"] == init
                  and e["iterations"]]
            if not es:
                continue
            n = min(len(e["iterations"]) for e in es)
            fin = [e["final"] for e in es if e["final"] is not None]
            conv = [e["converged"] for e in es]
            agg = {"arm": arm.name, "init": init, "seeds": len(es), "iterations": n,
                   "last_batch_reward": _mean_sd([e["iterations"][n - 1]["mean_reward"]
                                                  for e in es]),
                   "last_batch_safety": _mean_sd([e["iterations"][n - 1]["mean_safety"]
                                                  for e in es]),
                   "learning_safety": _mean_sd([float(np.mean(
                       [r["mean_safety"] for r in e["iterations"][:n]])) for e in es]),
                   "unsafe_rollouts": _mean_sd([e["unsafe_rollouts"] for e in es]),
                   "rollouts": _mean_sd([e["rollouts"] for e in es]),
                   "samples": int(np.mean([e["samples"] for e in es])),
                   "wall_s": _mean_sd([e["wall_s"] for e in es]),
                   "policy_kl": _mean_sd(kls := [float(np.median(ks)) for e in es if (ks := [
                       r["policy_kl"] for r in e["iterations"][:n]
                       if r.get("policy_kl") is not None])]),
                   # runs that recorded it (histories of older versions do not)
                   "policy_kl_runs": len(kls),
                   "converged": sum(c is not None for c in conv),
                   "converged_trajectories": _mean_sd([c["trajectories"] for c in conv
                                                       if c is not None]),
                   "converged_trajectories_run": _mean_sd([
                       c["trajectories_run"] for c in conv if c is not None]),
                   "finished": len(fin)}
            for k in ("fresh_reward", "fresh_safety", "drawn_reward", "drawn_safety"):
                agg[k] = _mean_sd([f[k] for f in fin])
            out[f"{arm.name}/{init}"] = agg
    return out


def _fmt(ms: tuple[float, ...], digits: int = 3) -> str:
    """``mean +- sd [+-t95]`` (see :func:`_mean_sd`); a single value alone."""
    m, s = ms[0], ms[1]
    if not np.isfinite(m):
        return "-"
    if not np.isfinite(s):
        return f"{m:.{digits}f}"
    t95 = f" [+-{ms[2]:.{digits}f}]" if len(ms) > 2 and np.isfinite(ms[2]) else ""
    return f"{m:.{digits}f} +- {s:.{digits}f}{t95}"


def _kl_cell(a: Mapping[str, Any]) -> str:
    """The policy-KL column: mean +- std over the runs that recorded it, and how many
    those were when fewer than all."""
    k = a.get("policy_kl_runs", a["seeds"])
    cell = _fmt(a["policy_kl"], 2)
    return cell if k in (0, a["seeds"]) else f"{cell} ({k} of {a['seeds']} runs)"


def _arm_mean(agg: dict[str, dict], arm: str, key: str) -> float:
    vals = [a[key][0] for a in agg.values() if a["arm"] == arm and np.isfinite(a[key][0])]
    return float(np.mean(vals)) if vals else float("nan")


def _per_run(entries: list[dict], key: str) -> dict[tuple[str, str, int], float]:
    """A figure of every run: ``fresh_reward`` / ``fresh_safety`` of its final evaluation,
    or ``learning_safety``, the mean batch safety over its iterations."""
    out = {}
    for e in entries:
        k = (e["arm"], e["init"], e["seed"])
        if key == "learning_safety" and e["iterations"]:
            out[k] = float(np.mean([r["mean_safety"] for r in e["iterations"]]))
        elif key != "learning_safety" and e["final"] is not None:
            out[k] = float(e["final"][key])
    return out


def paired(values: Mapping[tuple[str, str, int], float], pairs: list[tuple[tuple, tuple]]
           ) -> tuple[float, float, int]:
    """Mean of the paired differences ``values[a] - values[b]`` over the pairs both of
    whose runs have a value, the half-width of its 95% confidence interval (Student t;
    inf below two pairs) and the number of pairs."""
    from scipy import stats

    d = [values[a] - values[b] for a, b in pairs if a in values and b in values]
    if len(d) < 2:
        return (float(np.mean(d)) if d else float("nan")), float("inf"), len(d)
    half = float(stats.t.ppf(0.975, len(d) - 1) * np.std(d, ddof=1) / np.sqrt(len(d)))
    return float(np.mean(d)), half, len(d)


def _sign(mean: float, half: float) -> bool | None:
    """True if the interval lies above 0, False if below, None if it contains 0."""
    if not np.isfinite(mean) or not np.isfinite(half):
        return None
    return True if mean - half > 0 else (False if mean + half < 0 else None)


def outcome_rewards(runs: Mapping[RunKey, list[dict]]) -> dict[str, dict[str, float]]:
    """The rewards of every sample while learning, by outcome (``unsafe``, ``crossed``:
    safe with a reward above CROSSED, ``stalled``: safe and not): count, mean, max."""
    by: dict[str, list[float]] = {"unsafe": [], "crossed": [], "stalled": []}
    for h in runs.values():
        for r in h:
            for smp in r.get("samples_detail", []):
                key = ("unsafe" if not smp["safe"] else
                       "crossed" if smp["reward"] > CROSSED_REWARD else "stalled")
                by[key].append(float(smp["reward"]))
    return {k: {"n": len(v), "mean": float(np.mean(v)) if v else float("nan"),
                "max": float(np.max(v)) if v else float("nan")} for k, v in by.items()}


@dataclass(frozen=True)
class Claim:
    """One claim of the paper as the runs decide it."""

    number: int
    #: "holds", "does not hold", "not decided" or "not tested"
    verdict: str
    #: the report's paragraph: the claim, its verdict, its rule and the numbers
    text: str


def _claim_of(paragraph: str) -> Claim:
    """The Claim a paragraph of :func:`claims` states ("**Claim N** (...): verdict...")."""
    number = int(paragraph.split("**Claim ", 1)[1].split("**", 1)[0])
    rest = paragraph.split("): ", 1)[1]
    verdict = next(v for v in ("does not hold", "holds", "not decided", "not tested")
                   if rest.startswith(v))
    return Claim(number, verdict, paragraph)


def claims(exp: Any, agg: dict[str, dict], motion: Mapping[str, Any] | None,
           entries: list[dict] | None = None,
           outcomes: Mapping[str, Mapping[str, float]] | None = None) -> list[Claim]:
    """One paragraph per claim of the paper, with the rule that decides it and the
    numbers. Comparisons are paired by initial policy and seed (the arms of one seed share
    their first batch) and decided only when the 95% interval of the mean difference
    excludes the claim's boundary; a claim the runs cannot decide says so."""
    entries = entries or []
    arms = {a.name for a in exp.arms}
    inits = list(exp.initial_policies)
    planned = len(exp.arms) * len(inits) * exp.seeds
    finished = sum(1 for e in entries if e["final"] is not None)
    done = finished == planned
    tag = "" if done else f" ({finished} of {planned} runs finished: provisional)"
    out = []

    def verdict(ok: bool | None) -> str:
        return "not decided" if ok is None else ("holds" if ok else "does not hold")

    def missing(n: int, what: str, needs: str) -> str:
        return f"**Claim {n}** ({what}): not tested: the experiment lacks {needs}."

    def pairs(a: str, b: str) -> list[tuple[tuple, tuple]]:
        return [((a, i, s), (b, i, s)) for i in inits for s in range(exp.seeds)]

    def interval(m: float, h: float, n: int) -> str:
        return (f"{m:+.3f} (95% interval +-{h:.3f}, {n} paired runs)" if np.isfinite(h)
                else f"{m:+.3f} ({n} paired run{'s' if n != 1 else ''}: no interval)")

    fresh_r = _per_run(entries, "fresh_reward")
    fresh_s = _per_run(entries, "fresh_safety")
    learn_s = _per_run(entries, "learning_safety")

    c1 = "CREPS, expected safety >= 0.8, converges to high reward in the safe region"
    g = [a for a in agg.values() if a["arm"] == "creps_gauss"]
    if not g:
        out.append(missing(1, c1, "the creps_gauss arm"))
    else:
        runs_g = [e for e in entries if e["arm"] == "creps_gauss" and e["final"] is not None]
        ok = (all(e["final"]["fresh_safety"] >= SAFE_ENOUGH and e["converged"] is not None
                  for e in runs_g) if done else None)
        parts = "; ".join(
            f"from {a['init']}: fresh safety {_fmt(a['fresh_safety'], 2)}, fresh reward "
            f"{_fmt(a['fresh_reward'])}, converged in {a['converged']} of {a['seeds']} runs "
            f"after {_fmt(a['converged_trajectories'], 0)} trajectories" for a in g)
        out.append(f"**Claim 1** ({c1} within ~2000 simulated trajectories): "
                   f"{verdict(ok)}{tag}. Rule: in every creps_gauss run the fresh samples "
                   f"of the final policy have mean safety >= {SAFE_ENOUGH} and the batches "
                   f"converged (the table's rule). {parts}.")
    c2 = "without the safety constraint, REPS reaches a higher reward and a lower safety"
    if not {"creps_gauss", "reps"} <= arms:
        out.append(missing(2, c2, "the creps_gauss or the reps arm"))
    else:
        dr = paired(fresh_r, pairs("reps", "creps_gauss"))
        ds = paired(learn_s, pairs("creps_gauss", "reps"))
        signs = (_sign(dr[0], dr[1]), _sign(ds[0], ds[1]))
        ok = (False if False in signs else (True if signs == (True, True) else None)) \
            if done else None
        why = ""
        if outcomes and outcomes["unsafe"]["n"] and outcomes["crossed"]["n"]:
            u, c = outcomes["unsafe"], outcomes["crossed"]
            earned = (f"the {u['n']} unsafe samples of all runs earned at most "
                      f"{u['max']:.3f} (mean {u['mean']:.3f}), a safe crossing "
                      f"{c['mean']:.3f} on average ({c['n']} samples)")
            if learning_reward_of(exp) == "paper":
                why = (f" An unsafe sample's reward is its worst variant's over the whole "
                       f"trajectory (the rollout runs on after the unsafe event, as in the "
                       f"paper): {earned}, so reward alone does not steer away from "
                       f"unsafe samples; only a safety bound does.")
            else:
                why = (f" An unsafe sample's reward is its worst variant's up to the "
                       f"unsafe event, where the cautious verdict stops it: {earned}, so "
                       f"a reward-maximising update moves away from unsafe samples "
                       f"without a safety bound.")
        out.append(f"**Claim 2** ({c2}): {verdict(ok)}{tag}. Rule: REPS's fresh reward "
                   f"minus CREPS's, and CREPS's mean batch safety while learning minus "
                   f"REPS's, both above 0 with 95% confidence. Reward difference "
                   f"{interval(*dr)}; safety difference {interval(*ds)}.{why}")
    c3 = ("the importance-sampling upper-level policy reaches a higher expected safety "
          "than the Gaussian")
    if not {"creps_gauss", "creps_is"} <= arms:
        out.append(missing(3, c3, "the creps_gauss or the creps_is arm"))
    else:
        dl = paired(learn_s, pairs("creps_is", "creps_gauss"))
        df = paired(fresh_s, pairs("creps_is", "creps_gauss"))
        ok = _sign(dl[0], dl[1]) if done else None
        out.append(f"**Claim 3** ({c3}): {verdict(ok)}{tag}. Rule: creps_is's mean batch "
                   f"safety while learning minus creps_gauss's, decided when its 95% "
                   f"interval excludes 0. Difference {interval(*dl)}; on fresh samples of "
                   f"the final policies {interval(*df)}.")
    c4 = "the initial omega_1 has a large influence on safety"
    if len(inits) < 2:
        out.append(missing(4, c4, "a second initial policy"))
    else:
        a_i, b_i = inits[0], inits[1]
        pr = [((arm, a_i, s), (arm, b_i, s)) for arm in sorted(arms)
              for s in range(exp.seeds)]
        m, h, n = paired(learn_s, pr)
        large = 0.1
        ok = None
        if done and np.isfinite(h):
            if abs(m) - h >= large:
                ok = True
            elif abs(m) + h < large:
                ok = False
        per_arm = "; ".join(
            f"{arm}: {a_i} {agg[f'{arm}/{a_i}']['learning_safety'][0]:.2f}, {b_i} "
            f"{agg[f'{arm}/{b_i}']['learning_safety'][0]:.2f}" for arm in sorted(arms)
            if f"{arm}/{a_i}" in agg and f"{arm}/{b_i}" in agg)
        out.append(f"**Claim 4** ({c4}): {verdict(ok)}{tag}. Rule: the mean batch safety "
                   f"while learning from {a_i} minus from {b_i}, paired by arm and seed, is "
                   f"at least {large} in size with 95% confidence (holds), or its interval "
                   f"lies within +-{large} (does not hold). Difference {interval(m, h, n)}; "
                   f"{per_arm}.")
    c5 = "the learned CREPS policy moves no more dangerously than a reference"
    rows5 = motion["rows"] if motion else []
    ref = next((r for r in rows5 if r["policy"] == "climbing reference"), None)
    cr = [r for r in rows5 if r["policy"].startswith("creps_gauss/")]
    if not (ref and cr) and not done:
        out.append(f"**Claim 5** ({c5}): not decided{tag}: the motion comparison of the "
                   f"final policies runs when every run has finished.")
    elif not (ref and cr):
        out.append(missing(5, c5, "the motion comparison of a creps_gauss final policy"))
    else:
        worse = [r["policy"] for r in cr if r["accel_p99"] > ref["accel_p99"]
                 or r["pitch_p99"] > ref["pitch_p99"]]
        parts = "; ".join(f"{r['policy']}: accel p99 {r['accel_p99']:.1f}, max "
                          f"{r['accel_max']:.1f} m/s^2, |pitch| p99 {r['pitch_p99']:.1f} deg"
                          for r in cr)
        reps = [r for r in rows5 if r["policy"].startswith("reps/")]
        also = "; ".join(f"{r['policy']}: accel p99 {r['accel_p99']:.1f}, max "
                         f"{r['accel_max']:.1f} m/s^2, |pitch| p99 {r['pitch_p99']:.1f} deg"
                         for r in reps)
        out.append(f"**Claim 5** ({c5}): {verdict(not worse)}. Rule: 99th percentiles of "
                   f"base acceleration and |pitch| not above the climbing reference's "
                   f"(accel p99 {ref['accel_p99']:.1f}, max {ref['accel_max']:.1f} m/s^2, "
                   f"|pitch| p99 {ref['pitch_p99']:.1f} deg). {parts}."
                   + (f" The REPS result, for comparison: {also}." if also else ""))
    return [_claim_of(p) for p in out]


def compare_lines(this: list[Claim], setting: str, other_dir: Path,
                  relative_to: Path) -> list[str]:
    """The claims here and in another experiment directory (another learning-reward
    setting, from its ``summary.json``), side by side: one row per claim."""
    doc = json.loads((other_dir / "summary.json").read_text(encoding="utf-8"))
    theirs = {int(c["number"]): c["verdict"] for c in doc.get("claims", [])}
    try:
        link = other_dir.resolve().relative_to(relative_to.resolve())
    except ValueError:
        link = Path(os.path.relpath(other_dir.resolve(), relative_to.resolve()))
    lines = [f"| claim | this experiment (learning reward `{setting}`) "
             f"| [{link}]({link}/report.md) (`{doc.get('profile', '?')}`, learning reward "
             f"`{doc.get('learning_reward', '?')}`, {doc.get('seeds', '?')} seeds) |",
             "|---|---|---|"]
    for c in this:
        other = theirs.get(c.number, "not in its summary.json (its report predates the "
                                     "claims record: rewrite it with --report)")
        lines.append(f"| {c.number} | {c.verdict} | {other} |")
    return lines


def learning_reward_of(exp: Any) -> str:
    """The experiment's learning-reward setting (its profile's, else config/sim.yaml's)."""
    mode = getattr(exp, "learning_reward", None)
    if mode is None:
        from creps_ros.sim.config import load_config

        mode = load_config().cautious.learning_reward
    return str(mode)


def write_report(out: Path, exp: Any, runs: Mapping[RunKey, list[dict]],
                 finals: Mapping[RunKey, Mapping[str, Any]], wall: float | None,
                 compare: Path | None = None) -> None:
    """summary.json, report.md, summary.md (the table alone), fig4/fig5 and history/;
    ``wall``: the wall time of the invocation that wrote it (None: the report alone was
    rewritten; the runs' own times are in the table); ``compare``: another experiment
    directory whose claims the report sets beside these (another learning-reward
    setting)."""
    code = commit()   # before anything here is rewritten
    entries = [run_entry(k, h, finals.get(k)) for k, h in sorted(runs.items())]
    agg = aggregate(exp, entries)
    motion_path = out / "motion.json"
    motion = json.loads(motion_path.read_text(encoding="utf-8")) if motion_path.exists() \
        else None
    fig6_path = out / FIG6_DATA   # the fig6 module writes it
    fig6 = json.loads(fig6_path.read_text(encoding="utf-8")) if fig6_path.exists() else None
    decided = claims(exp, agg, motion, entries, outcome_rewards(runs))
    setting = learning_reward_of(exp)
    atomic_write_text(out / "summary.json", json.dumps(
        {"commit": code, "profile": exp.profile, "machine": machine(),
         "learning_reward": setting,
         "iterations": exp.iterations, "samples": exp.samples, "seeds": exp.seeds,
         "arms": entries, "aggregate": agg,
         "claims": [{"number": c.number, "verdict": c.verdict} for c in decided]},
        indent=1))
    side = compare_lines(decided, setting, compare, out) if compare is not None else []
    history = out / "history"
    history.mkdir(exist_ok=True)
    for key, h in runs.items():
        lines = [json.dumps({"iteration": r["iteration"], **s})
                 for r in h for s in r.get("samples_detail", [])]
        atomic_write_text(history / f"{run_name(key)}.jsonl", "\n".join(lines) + "\n")
    table = ["| arm | initial policy | seeds | iterations | last batch reward | last batch "
             "safety | fresh reward | fresh safety | drawn-model reward | drawn-model safety "
             "| converged (runs; trajectories nominal / run) | unsafe samples while learning | "
             "policy KL per update (median) | trajectories run | wall [s] |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for a in agg.values():
        table.append(
            f"| {a['arm']} | {a['init']} | {a['seeds']} | {a['iterations']} | "
            f"{_fmt(a['last_batch_reward'])} | {_fmt(a['last_batch_safety'], 2)} | "
            f"{_fmt(a['fresh_reward'])} | {_fmt(a['fresh_safety'], 2)} | "
            f"{_fmt(a['drawn_reward'])} | {_fmt(a['drawn_safety'], 2)} | "
            f"{a['converged']} of {a['seeds']}, {_fmt(a['converged_trajectories'], 0)} / "
            f"{_fmt(a['converged_trajectories_run'], 0)} | "
            f"{_fmt(a['unsafe_rollouts'], 1)} | {_kl_cell(a)} | "
            f"{_fmt(a['rollouts'], 0)} | "
            f"{_fmt(a['wall_s'], 0)} |")
    head = (f"Experiment `{exp.profile}`: {exp.iterations} iterations x {exp.samples} "
            f"cautious samples per run, {exp.seeds} seed(s) per arm and initial policy; "
            f"learning reward `{learning_reward_of(exp)}`. Every cell: mean +- sample "
            f"standard deviation (ddof 1) [+- half-width of the mean's 95% Student-t "
            f"interval] over the seeds.")
    motion_lines = motion_table(motion) if motion else []
    fig6_lines = [caption(fig6), ""] if fig6 else []
    context_path = out / "context" / "summary.md"   # the contextual part writes it
    context_lines = context_path.read_text(encoding="utf-8").splitlines() \
        if context_path.exists() else []
    atomic_write_text(out / "summary.md", "\n".join(
        [head, "", *table, *([""] + motion_lines if motion_lines else []),
         *([f"\nWall time of this invocation: {wall:.0f} s."] if wall is not None else [])])
        + "\n")
    legend = [
        "Columns: *last batch* are the plain means over the last iteration's batch (what the "
        "paper's Figs. 4-5 plot); *fresh* are new samples of each run's final upper-level "
        "policy, judged as the gate judges (every cautious variant, worst-case reward, new "
        "start offsets); *drawn-model* are those samples once more, each on one model drawn "
        "inside the gate's uncertainty ranges, run to the full 30 s with the ground-truth "
        "limits; *converged* counts the runs that reached a plateau: from some iteration "
        f"on every batch's mean reward is at least {CONVERGED_REWARD} (an absolute level: a "
        f"stall earns ~0.05, a crossing ~0.96) and none beats that iteration's by more "
        f"than {PLATEAU}, over at least {PLATEAU_BATCHES} batches (a run still rising at "
        "its last iteration, or one that never crossed, has not converged), and the "
        "trajectories until then, nominal (samples x variants, as the paper counts them) "
        "and run (the variant rollouts run: a sample's stall screen or unsafe stop spares "
        "the rest); "
        "*unsafe samples* were judged unsafe in at least one variant while learning; "
        "*policy KL* is the KL divergence of each refitted upper-level policy from the one "
        "before it (the update bounds the sample weights' KL by epsilon, not this one: with "
        "few samples the refit can move further by sampling noise alone; CMA-ES: none).",
        "Figures: `fig4_safety.png` (batch mean safety, the bound dotted), "
        f"`fig5_reward.png` (batch mean reward), `{FIG6_FIGURE}` (Fig. 6: the learned CREPS "
        "policy's mean against the climbing reference). Every rollout: "
        "`history/<arm>_<initial policy>_seed<k>.jsonl`; the final policies: "
        "`policies/` (the package's policy format)."]
    atomic_write_text(out / "report.md", "\n".join(
        [f"# The simulation-phase experiment, profile `{exp.profile}`", "", head, "",
         *table, "", *legend, "", "## The paper's claims", "",
         *[c.text + "\n" for c in decided],
         *(["The claims in both learning-reward settings (the stop at the first unsafe "
            "event, docs/method.md, changes what an unsafe sample earns while learning; "
            "the gate's verdicts are the same in both):", "", *side, ""] if side else []),
         *(["## Motion (Fig. 6)", "", *fig6_lines, *motion_lines, ""]
           if fig6_lines or motion_lines else []),
         *(["## Context: the step height", "", *context_lines, ""] if context_lines else []),
         f"Commit {code}; {machine()}"
         + (f"; wall time of the last invocation {wall:.0f} s." if wall is not None else ".")])
        + "\n")
    plot_curves(out, exp, runs)


def motion_table(doc: Mapping[str, Any]) -> list[str]:
    lines = [f"Motion of the final policies ({doc['model']}; ground-truth hard-hit limit "
             f"{doc['hit_limit']:g} m/s^2), each arm and initial policy cycling through "
             f"its seeds' final means:", "",
             "| policy | rollouts | safe | crossed | mean reward | accel p50 / p99 / max "
             "[m/s^2] | abs pitch p50 / p99 / max [deg] |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in doc["rows"]:
        lines.append(f"| {r['policy']} | {r['rollouts']} | {r['safe']} | {r['crossed']} | "
                     f"{r['mean_reward']:.3f} | {r['accel_p50']:.1f} / {r['accel_p99']:.1f} / "
                     f"{r['accel_max']:.1f} | {r['pitch_p50']:.1f} / {r['pitch_p99']:.1f} / "
                     f"{r['pitch_max']:.1f} |")
    return lines


def plot_curves(out: Path, exp: Any, runs: Mapping[RunKey, list[dict]]) -> None:
    """Figs. 4 and 5 as the paper lays them out: batch mean safety and reward against
    simulated trajectories, one line per arm (the mean over the seeds) with a band of the
    mean's 95% Student-t interval, one panel per initial policy, the same y range in every
    panel and the legend below the panels. The bottom axis counts nominal trajectories
    (samples x variants, as the paper does); the top axis the variant rollouts actually
    run (mean over the runs of every arm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    inits = list(exp.initial_policies)
    for fname, key, label in (("fig4_safety.png", "mean_safety", "batch mean safety"),
                              ("fig5_reward.png", "mean_reward", "batch mean reward")):
        fig, axes = plt.subplots(1, len(inits), figsize=(5.2 * len(inits), 4.4),
                                 squeeze=False, sharey=True)
        handles: dict[str, Any] = {}
        for col, init in enumerate(inits):
            ax = axes[0, col]
            ran: dict[int, list[float]] = {}
            for arm in exp.arms:
                hs = [h for s in range(exp.seeds) if (h := runs.get((arm.name, init, s)))]
                if not hs:
                    continue
                n = min(len(h) for h in hs)
                x = [hs[0][i]["nominal_trajectories"] for i in range(n)]
                for h in hs:
                    for i in range(n):
                        ran.setdefault(x[i], []).append(h[i]["trajectories"])
                vals = np.array([[h[i][key] for i in range(n)] for h in hs])
                m = vals.mean(0)
                (line,) = ax.plot(x, m, "o-", ms=3, label=f"{arm.name} ({len(hs)} seeds)")
                handles[line.get_label()] = line
                if len(hs) > 1:
                    half = (stats.t.ppf(0.975, len(hs) - 1) * vals.std(0, ddof=1)
                            / np.sqrt(len(hs)))
                    band = ax.fill_between(x, m - half, m + half, alpha=0.15,
                                           color=line.get_color())
                    handles.setdefault("band: 95% t-interval of the mean over seeds", band)
            if key == "mean_safety":
                bound = ax.axhline(exp.settings.min_expected[0], color="k", lw=0.8, ls=":")
                handles.setdefault("expected-safety bound (CREPS)", bound)
            ax.set_ylim(-0.02, 1.02)
            ax.set(title=f"initial policy: {init}", xlabel="simulated trajectories, nominal "
                   "(samples x variants)")
            if col == 0:
                ax.set_ylabel(label)
            if ran:
                top = ax.twiny()
                top.set_xlim(ax.get_xlim())
                ticks = sorted(ran)[1::2] if len(ran) > 6 else sorted(ran)
                top.set_xticks(ticks)
                top.set_xticklabels([f"{np.mean(ran[t]):.0f}" for t in ticks], fontsize=7)
                top.set_xlabel("rollouts run (mean over runs)", fontsize=8)
        fig.suptitle(f"Fig. {4 if key == 'mean_safety' else 5}: {label}, {exp.samples} "
                     f"cautious samples per iteration, learning reward "
                     f"{learning_reward_of(exp)}", fontsize=9)
        if handles:
            fig.legend(list(handles.values()), list(handles), loc="lower center",
                       ncol=min(4, len(handles)), fontsize=7, frameon=False)
        fig.tight_layout(rect=(0, 0.1, 1, 1))
        fig.savefig(out / fname, dpi=100)
        plt.close(fig)
