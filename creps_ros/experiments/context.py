"""The experiment's contextual part: the obstacle's height as the context s.

The paper leaves contextual learning as future work. Here one contextual CREPS run learns
a linear-Gaussian upper-level policy ``omega ~ N(mean + gain @ phi(s), cov)`` with the
step height s drawn uniformly from the design's range for every sample, and
``phi(s) = (s - middle) / half-width`` (so the policy's plain mean is the one for the
middle of the range). Against it, one context-free run per evaluation height learns on
that height alone; together they get the contextual run's budget (``samples /
len(eval_heights)`` per iteration each, the same iterations). Every sample is judged as
the gate judges a candidate, on its own step (``CautiousEvaluator.evaluate_batch`` with a
terrain per sample).

Each final policy is judged on ``fresh_samples`` new samples at every evaluation height
(the contextual policy sampled at that height's features), with the same start offsets
for the contextual and the context-free policy of a height (paired). Outputs, next to
the experiment's: ``DIR/context/summary.json`` and ``summary.md`` (a table per height;
``report.md`` includes it), ``DIR/fig_context.png``, ``DIR/context/history/`` (every
sample, with its height) and ``DIR/context/policies/`` (the final policies). Resumable
like the arms: a run's state is saved after every iteration.
"""

from __future__ import annotations

import dataclasses
import json
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.common.fileio import atomic_write_text
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.policies import initial_policy
from creps_ros.core.search import ConstrainedREPS
from creps_ros.experiments.design import ContextDesign, Experiment
from creps_ros.experiments.report import CROSSED_REWARD
from creps_ros.experiments.run import STATE_FORMAT, load_state, run_iteration, save_state
from creps_ros.sim.quiet import c_stdout_redirected

CONTEXTUAL = "contextual"
#: verdict seeds (start offsets, noise) of the contextual part: learning at
#: 10**6 * seed + LEARN_SEED_OFFSET + 10**4 * run index, the final evaluation at
#: 10**6 * seed + FRESH_SEED_OFFSET + 10**3 * height index (the arms use 0 and 500,000)
LEARN_SEED_OFFSET = 200_000
FRESH_SEED_OFFSET = 800_000


class StepFeatures:
    """phi(s) = (s - middle) / half-width of the height range: -1 .. 1 (picklable, so
    the search object checkpoints)."""

    def __init__(self, low: float, high: float) -> None:
        self.middle, self.half = (low + high) / 2.0, (high - low) / 2.0

    def __call__(self, contexts: np.ndarray) -> np.ndarray:
        return (np.asarray(contexts, dtype=float) - self.middle) / self.half


class UniformHeights:
    """The context distribution mu(s): heights uniform in [low, high], shape (n, 1)."""

    def __init__(self, low: float, high: float) -> None:
        self.low, self.high = float(low), float(high)

    def __call__(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.low, self.high, size=(n, 1))


def step_terrain(height: float) -> dict[str, Any]:
    """The ``terrain`` fields of a step of ``height`` [m], square to the approach."""
    return {"kind": "step", "step_height": float(height), "yaw": 0.0}


def free_name(height: float) -> str:
    """The context-free run of one height, e.g. ``free_130mm``."""
    return f"free_{round(height * 1000):d}mm"


def run_names(design: ContextDesign) -> list[tuple[str, float | None]]:
    """(name, height) of every run of a seed: the contextual one (no height) first."""
    return [(CONTEXTUAL, None), *((free_name(h), h) for h in design.eval_heights)]


def new_state(exp: Experiment, design: ContextDesign, name: str, seed: int) -> dict[str, Any]:
    index = [n for n, _ in run_names(design)].index(name)
    contextual = name == CONTEXTUAL
    settings = dataclasses.replace(
        exp.settings, n_samples=design.samples if contextual else design.free_samples,
        min_expected=(design.arm.min_safety, *exp.settings.min_expected[1:]))
    rng = np.random.default_rng([seed, zlib.crc32(f"context/{name}".encode())])
    mean, std = np.asarray(design.mean, float), np.asarray(design.std, float)
    if contextual:
        lo, hi = design.heights
        policy = LinearGaussianPolicy(mean, np.diag(std ** 2), gain=np.zeros((len(mean), 1)))
        search = ConstrainedREPS(policy, settings, rng, context_sampler=UniformHeights(lo, hi),
                                 features=StepFeatures(lo, hi))
    else:
        search = ConstrainedREPS(initial_policy("gaussian", mean, std), settings, rng)
    return {"format": STATE_FORMAT, "search": search, "history": [],
            "trajectories": 0,
            "evaluator": {"batch_seed": 10**6 * seed + LEARN_SEED_OFFSET + 10**4 * index,
                          "failures": None}}


def evaluate_final(state: dict[str, Any], design: ContextDesign, evaluator: Any,
                   name: str, seed: int) -> dict[str, Any]:
    """The final policy on ``fresh_samples`` new samples at every evaluation height
    (context-free: only its own), judged as the gate judges, on that height's step."""
    search = state["search"]
    rng = np.random.default_rng([seed, zlib.crc32(f"context/{name}".encode()), 1])
    out = []
    for j, h in enumerate(design.eval_heights):
        if name != CONTEXTUAL and free_name(h) != name:
            continue
        n = design.fresh_samples
        if name == CONTEXTUAL:
            feats = np.repeat(search.features(np.array([[h]])), n, axis=0)
            omegas = search.policy.sample(rng, contexts=feats)
        else:
            omegas = search.policy.sample(rng, n)
        evaluator.restore({"batch_seed": 10**6 * seed + FRESH_SEED_OFFSET + 10**3 * j,
                           "failures": [0] * evaluator.n_variants})
        rewards, cons = evaluator.evaluate_batch(omegas, terrains=[step_terrain(h)] * n)
        verdicts = evaluator.last_verdicts
        out.append({
            "height": h, "fresh_samples": n, "fresh_reward": float(np.mean(rewards)),
            "fresh_safety": float(np.mean(cons[:, 0])),
            "fresh_crossed": sum(1 for v in verdicts if v.safe and v.reward > CROSSED_REWARD),
            "samples": [{"omega": [float(x) for x in w], "reward": float(r),
                         "safe": bool(k[0]),
                         "event": None if v.first_unsafe is None else v.first_unsafe.cause}
                        for w, r, k, v in zip(omegas, rewards, cons, verdicts, strict=True)]})
    return {"heights": out}


def run_context(out: Path, exp: Experiment, evaluator: Any,
                after_iteration: Callable[[], None] | None = None) -> None:
    """Every seed's contextual and context-free runs, resuming from their states (the
    caller has checked ``DIR/context/experiment.json`` against the design);
    ``after_iteration`` runs after each saved iteration (e.g. to rewrite report.md)."""
    design = exp.context
    assert design is not None
    base = out / "context"
    base.mkdir(parents=True, exist_ok=True)
    key_path = base / "experiment.json"
    if not key_path.exists():
        atomic_write_text(key_path, json.dumps(design.key(evaluator.model_id), indent=1))
    print(f"context {design.name}: step height {design.heights[0]:g}-{design.heights[1]:g} m, "
          f"{design.iterations} x {design.samples} samples contextual against "
          f"{design.iterations} x {design.free_samples} per height at "
          f"{', '.join(f'{h:g}' for h in design.eval_heights)} m, {design.seeds} seed(s)",
          flush=True)
    for seed in range(design.seeds):
        for name, height in run_names(design):
            run_dir = base / name / f"seed{seed}"
            run_dir.mkdir(parents=True, exist_ok=True)
            state = load_state(run_dir / "state.pkl") or new_state(exp, design, name, seed)
            fixed = None if height is None else step_terrain(height)

            def terrain(c: Any, fixed: dict[str, Any] | None = fixed) -> dict[str, Any]:
                return fixed if fixed is not None else step_terrain(float(c.context[0]))

            while len(state["history"]) < design.iterations:
                with c_stdout_redirected(to_stderr=False):
                    row = run_iteration(state, design.arm, evaluator, terrain,
                                        learning_reward=exp.learning_reward)
                save_state(run_dir / "state.pkl", state)
                print(f"  {name:<11} seed {seed} it {row['iteration']:>2}: mean reward "
                      f"{row['mean_reward']:.3f}, safety {row['mean_safety']:.2f}, crossed "
                      f"{row['crossed']}/{row['samples']}, {row['wall_s']:.0f} s", flush=True)
                write_context_report(out, exp)
                if after_iteration is not None:
                    after_iteration()
            if "final" not in state:
                t0 = time.perf_counter()
                with c_stdout_redirected(to_stderr=False):
                    state["final"] = evaluate_final(state, design, evaluator, name, seed)
                state["final"]["wall_s"] = round(time.perf_counter() - t0, 2)
                save_state(run_dir / "state.pkl", state)
                for f in state["final"]["heights"]:
                    print(f"  {name:<11} seed {seed} final at {f['height']:g} m: fresh reward "
                          f"{f['fresh_reward']:.3f}, safety {f['fresh_safety']:.2f}, crossed "
                          f"{f['fresh_crossed']}/{f['fresh_samples']}", flush=True)
            write_context_report(out, exp)


def _load_runs(out: Path, design: ContextDesign) -> dict[tuple[str, int], dict[str, Any]]:
    runs = {}
    for seed in range(design.seeds):
        for name, _ in run_names(design):
            state = load_state(out / "context" / name / f"seed{seed}" / "state.pkl")
            if state is not None:
                runs[(name, seed)] = state
    return runs


def _stats(values: list[float]) -> dict[str, Any]:
    arr = np.asarray(values, dtype=float)
    return {"n": int(arr.size), "mean": float(arr.mean()) if arr.size else None,
            "std": float(arr.std()) if arr.size else None}


def write_context_report(out: Path, exp: Experiment) -> None:
    """``DIR/context/summary.json``, ``summary.md``, history, policies and
    ``DIR/fig_context.png``, from the runs' saved states."""
    design = exp.context
    assert design is not None
    base = out / "context"
    runs = _load_runs(out, design)
    (base / "history").mkdir(parents=True, exist_ok=True)
    (base / "policies").mkdir(exist_ok=True)
    entries = []
    heights = dict(run_names(design))
    for (name, seed), state in runs.items():   # seed by seed, in run_names order
        hist = state["history"]
        # every sample with the step height it was judged on
        lines = [json.dumps({"iteration": r["iteration"], **s,
                             "height": s["context"][0] if name == CONTEXTUAL
                             else heights[name]})
                 for r in hist for s in r.get("samples_detail", [])]
        atomic_write_text(base / "history" / f"{name}_seed{seed}.jsonl", "\n".join(lines) + "\n")
        if "final" in state:
            state["search"].policy.save(base / "policies" / f"{name}_seed{seed}.json")
        entries.append({
            "run": name, "seed": seed,
            "height": heights[name],
            "iterations": [{k: v for k, v in r.items() if k != "samples_detail"}
                           for r in hist],
            "unsafe_rollouts": sum(1 for r in hist for s in r.get("samples_detail", [])
                                   if not s["safe"]),
            "samples": sum(r["samples"] for r in hist), "trajectories": state["trajectories"],
            "wall_s": round(sum(r["wall_s"] for r in hist), 1),
            "final": state.get("final")})
    per_height = []
    for h in design.eval_heights:
        row: dict[str, Any] = {"height": h}
        for label, name in (("contextual", CONTEXTUAL), ("free", free_name(h))):
            finals = [f for e in entries if e["run"] == name and e["final"]
                      for f in e["final"]["heights"] if f["height"] == h]
            row[label] = {key: _stats([f[key] for f in finals])
                          for key in ("fresh_reward", "fresh_safety")}
            row[label]["fresh_crossed"] = sum(f["fresh_crossed"] for f in finals)
            row[label]["fresh_samples"] = sum(f["fresh_samples"] for f in finals)
        per_height.append(row)
    doc = {"design": json.loads(json.dumps(dataclasses.asdict(design), default=str)),
           "runs": entries, "per_height": per_height}
    atomic_write_text(base / "summary.json", json.dumps(doc, indent=1))
    atomic_write_text(base / "summary.md", "\n".join(summary_lines(design, entries,
                                                                   per_height)) + "\n")
    plot_context(out / "fig_context.png", design, per_height, entries)


def _fmt(stats: dict[str, Any], digits: int = 3) -> str:
    if not stats["n"]:
        return "-"
    if stats["n"] == 1:
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} +- {stats['std']:.{digits}f}"


def summary_lines(design: ContextDesign, entries: list[dict], per_height: list[dict]
                  ) -> list[str]:
    """The contextual part as markdown: the budget, a table per height, the learning."""
    seeds_done = {e["seed"] for e in entries if e["final"]}
    lo, hi = design.heights
    lines = [
        f"Step height as the context s, uniform in {lo * 1000:.0f}-{hi * 1000:.0f} mm per "
        f"sample, phi(s) = (s - {(lo + hi) / 2 * 1000:.0f} mm) / "
        f"{(hi - lo) / 2 * 1000:.0f} mm, arm `{design.arm.name}` from "
        f"`{design.initial_policy}`: one contextual run of {design.iterations} x "
        f"{design.samples} cautious samples against one context-free run per height of "
        f"{design.iterations} x {design.free_samples} (the same total number of samples; "
        f"the context-free updates see fewer samples each). The bound of expected safety >= "
        f"{design.arm.min_safety:g} holds per height for a context-free run, and only on "
        f"average over the drawn heights for the contextual one. Final policies judged on "
        f"{design.fresh_samples} fresh samples at each height a context-free run learned "
        f"on, the same start offsets for both; mean +- std over {len(seeds_done)} of "
        f"{design.seeds} seed(s) finished. `fig_context.png`:", "",
        "| height | contextual fresh reward | contextual fresh safety | contextual crossed "
        "| context-free fresh reward | context-free fresh safety | context-free crossed |",
        "|---:|---:|---:|---:|---:|---:|---:|"]
    for row in per_height:
        c, f = row["contextual"], row["free"]
        lines.append(
            f"| {row['height'] * 1000:.0f} mm | {_fmt(c['fresh_reward'])} | "
            f"{_fmt(c['fresh_safety'], 2)} | {c['fresh_crossed']} of {c['fresh_samples']} | "
            f"{_fmt(f['fresh_reward'])} | {_fmt(f['fresh_safety'], 2)} | "
            f"{f['fresh_crossed']} of {f['fresh_samples']} |")
    lines += ["", "| run | seed | iterations | samples | trajectories run | unsafe samples "
              "while learning | last batch reward | last batch safety | wall [s] |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for e in entries:
        last = e["iterations"][-1] if e["iterations"] else None
        lines.append(
            f"| {e['run']} | {e['seed']} | {len(e['iterations'])} | {e['samples']} | "
            f"{e['trajectories']} | {e['unsafe_rollouts']} | "
            f"{'-' if last is None else format(last['mean_reward'], '.3f')} | "
            f"{'-' if last is None else format(last['mean_safety'], '.2f')} | "
            f"{e['wall_s']:.0f} |")
    return lines


def plot_context(path: Path, design: ContextDesign, per_height: list[dict],
                 entries: list[dict]) -> None:
    """Fresh-sample reward and safety per height, contextual against context-free (one
    dot per seed, the mean as a line), and the contextual run's learning curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    hs = [r["height"] * 1000 for r in per_height]
    for ax, key, label in ((axes[0], "fresh_reward", "fresh-sample reward"),
                           (axes[1], "fresh_safety", "fresh-sample safety")):
        for side, run_of, style in (("contextual", lambda h: CONTEXTUAL, "o-"),
                                    ("context-free", free_name, "s--")):
            means, xs, dots = [], [], []
            for h in design.eval_heights:
                vals = [f[key] for e in entries if e["run"] == run_of(h) and e["final"]
                        for f in e["final"]["heights"] if f["height"] == h]
                dots += [(h * 1000, v) for v in vals]
                if vals:
                    xs.append(h * 1000)
                    means.append(float(np.mean(vals)))
            if xs:
                line, = ax.plot(xs, means, style, label=side)
                if dots:
                    ax.scatter(*zip(*dots, strict=True), s=10, color=line.get_color(),
                               alpha=0.5)
        if key == "fresh_safety":
            ax.axhline(design.arm.min_safety, color="k", lw=0.8, ls=":",
                       label="bound (contextual: on average over heights)")
            ax.set_ylim(-0.02, 1.02)
        ax.set(xlabel="step height [mm]", ylabel=label, xticks=hs)
        if ax.get_lines():
            ax.legend(fontsize=7)
    ax = axes[2]
    for e in entries:
        if e["run"] == CONTEXTUAL and e["iterations"]:
            ax.plot([r["iteration"] for r in e["iterations"]],
                    [r["mean_reward"] for r in e["iterations"]], "o-", ms=3,
                    label=f"contextual, seed {e['seed']}")
    ax.set(xlabel="iteration", ylabel="batch mean reward (heights drawn)")
    if ax.get_lines():
        ax.legend(fontsize=7)
    fig.suptitle(f"Step height as context: {design.iterations} x {design.samples} contextual "
                 f"samples against {design.iterations} x {design.free_samples} per height",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
