"""The paper's Fig. 6 for an experiment: the base acceleration (and |pitch|) of the learned
CREPS policy's mean against the hand-made climbing reference, as relative histograms.

The paper compares 10 rollouts of its learned (ST task) policy with 10 of its AT policy;
the AT policy is not available here, so the reference is ``creps_ros.sim.references.CLIMB``.
The learned policy is the mean of one finished ``creps_gauss`` run's final policy (its
``policies/`` file): of the runs whose fresh samples were safe in at least ``min_safety``
of cases (the report's SAFE_ENOUGH), the one with the highest fresh reward (of all finished
runs if none was). Both policies run in the nominal model through
:func:`creps_ros.sim.motion.sample_motion`, the rollouts of the motion table, with the same
episode seeds ``seed .. seed + rollouts - 1``.

``fig6.json`` holds the histograms and the figures the report's caption quotes
(:func:`caption`); ``fig6_acceleration_pitch.png`` draws them (:func:`plot_fig6`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from creps_ros.common.fileio import atomic_write_text

if TYPE_CHECKING:
    from creps_ros.sim.config import SimConfig
    from creps_ros.sim.executors import Executor
    from creps_ros.sim.motion import MotionSample

FIGURE = "fig6_acceleration_pitch.png"
DATA = "fig6.json"
#: rollouts per policy, as in the paper
ROLLOUTS = 10
#: the learned policy's arm
ARM = "creps_gauss"
REFERENCE = "climbing reference"

RunKey = tuple[str, str, int]
#: histogram bin widths: acceleration [m/s^2], |pitch| [deg]; a bar's height is the
#: fraction of the policy's control steps in its bin (relative histograms, as the paper's)
ACCEL_BIN = 1.0
PITCH_BIN = 1.0


def learned_run(finals: Mapping[RunKey, Mapping[str, Any]], min_safety: float
                ) -> RunKey | None:
    """The creps_gauss run whose final policy Fig. 6 shows (the module's rule); None: no
    creps_gauss run has finished."""
    done = sorted(k for k in finals if k[0] == ARM)
    if not done:
        return None
    safe = [k for k in done if finals[k]["fresh_safety"] >= min_safety] or done
    return max(safe, key=lambda k: finals[k]["fresh_reward"])   # first of equals


def _edges(top: float, width: float) -> np.ndarray:
    return np.arange(0.0, np.ceil(top / width) * width + width / 2, width)


def fig6_data(learned: str, omega: Any, rollouts: int = ROLLOUTS, seed: int = 0,
              config: SimConfig | None = None, executor: Executor | None = None
              ) -> dict[str, Any]:
    """Fig. 6's data: ``rollouts`` rollouts of ``omega`` (the learned policy's mean, of
    run ``learned``) and of the climbing reference, episode seeds ``seed`` on; the same
    bins for both, relative histograms, and each policy's figures."""
    from creps_ros.sim.config import load_config
    from creps_ros.sim.motion import sample_motion
    from creps_ros.sim.references import CLIMB

    cfg = config if config is not None else load_config()
    samples = [sample_motion(f"learned CREPS mean ({learned})", [omega], rollouts, cfg,
                             seed=seed, executor=executor),
               sample_motion(REFERENCE, [CLIMB], rollouts, cfg, seed=seed,
                             executor=executor)]
    sf, scale = cfg.safety, cfg.cautious.threshold_scale
    accel_edges = _edges(max(1.05 * sf.hit_limit,
                             *(float(s.base_accel.max()) for s in samples)), ACCEL_BIN)
    pitch_edges = _edges(max(1.05 * sf.tilt_limit_deg,
                             *(float(np.abs(s.pitch_deg).max()) for s in samples)), PITCH_BIN)
    return {"figure": FIGURE, "learned_run": learned, "rollouts": rollouts,
            "episode_seeds": [seed, seed + rollouts - 1],
            "model": "nominal (config/sim.yaml), exact height, early termination",
            "control_hz": cfg.episode.control_hz,
            "hit_limit": sf.hit_limit, "verdict_hit_limit": sf.hit_limit * scale,
            "tilt_limit_deg": sf.tilt_limit_deg,
            "verdict_tilt_limit_deg": sf.tilt_limit_deg * scale,
            "accel_edges": accel_edges.tolist(), "pitch_edges": pitch_edges.tolist(),
            "policies": [policy_entry(s, accel_edges, pitch_edges, sf.hit_limit,
                                      sf.hit_limit * scale) for s in samples]}


def policy_entry(s: MotionSample, accel_edges: np.ndarray, pitch_edges: np.ndarray,
                 hit_limit: float, verdict_hit_limit: float) -> dict[str, Any]:
    """One policy of Fig. 6: its histograms and the figures the caption quotes."""
    accel, pitch = s.base_accel, np.abs(s.pitch_deg)
    return {"name": s.name, "omega": list(s.omegas[0]), "rollouts": s.rollouts,
            "steps": int(accel.size), "safe": s.safe, "crossed": s.crossed,
            "mean_reward": s.mean_reward,
            "above_hit_limit": int(np.sum(accel > hit_limit)),
            "above_verdict_hit_limit": int(np.sum(accel > verdict_hit_limit)),
            "accel_p99": float(np.quantile(accel, 0.99)), "accel_max": float(accel.max()),
            "pitch_p99": float(np.quantile(pitch, 0.99)), "pitch_max": float(pitch.max()),
            "accel_fraction": (np.histogram(accel, accel_edges)[0] / accel.size).tolist(),
            "pitch_fraction": (np.histogram(pitch, pitch_edges)[0] / pitch.size).tolist()}


def caption(doc: Mapping[str, Any]) -> str:
    """The report's caption of Fig. 6, every figure from ``doc`` (:func:`fig6_data`)."""
    learned, ref = doc["policies"]

    def both(key: str, digits: int = 1) -> str:
        return f"{learned[key]:.{digits}f} and {ref[key]:.{digits}f}"

    def above(p: Mapping[str, Any], key: str) -> str:
        return f"{p[key]} of {p['steps']} ({100 * p[key] / p['steps']:.2f}%)"

    s0, s1 = doc["episode_seeds"]
    chosen = "" if doc.get("min_fresh_safety") is None else (
        f": of the {ARM} runs safe in at least {doc['min_fresh_safety']:g} of their fresh "
        f"samples, the highest fresh reward")
    return (f"Fig. 6 (`{doc['figure']}`): the learned CREPS policy's mean "
            f"({doc['learned_run']}{chosen}) against the hand-made {ref['name']} (in place "
            f"of the paper's AT policy), {doc['rollouts']} rollouts each on episode seeds "
            f"{s0}-{s1} in the nominal model. Control steps above the ground-truth hard-hit "
            f"limit of {doc['hit_limit']:g} m/s^2: {above(learned, 'above_hit_limit')} "
            f"learned, {above(ref, 'above_hit_limit')} reference (above the cautious "
            f"verdict's {doc['verdict_hit_limit']:g} m/s^2: "
            f"{learned['above_verdict_hit_limit']} and {ref['above_verdict_hit_limit']}). "
            f"Base acceleration p99 {both('accel_p99')} m/s^2, max {both('accel_max')} "
            f"m/s^2; |pitch| p99 {both('pitch_p99')} deg, max {both('pitch_max')} deg "
            f"(learned, reference); safe {learned['safe']} and {ref['safe']}, crossed "
            f"{learned['crossed']} and {ref['crossed']} of {doc['rollouts']}.")


def plot_fig6(path: Path, doc: Mapping[str, Any]) -> None:
    """Fig. 6 as a PNG: the acceleration and |pitch| histograms of the two policies (log
    scale), the ground-truth and the cautious verdict's limits marked, the legend below
    the panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_p) = plt.subplots(1, 2, figsize=(11, 4.6), width_ratios=(3, 2))
    handles: dict[str, Any] = {}
    for p, color in zip(doc["policies"], ("C0", "C1"), strict=True):
        label = (f"{p['name']}: {p['safe']}/{p['rollouts']} safe, {p['crossed']} crossed, "
                 f"{p['steps']} control steps")
        for ax, key, edges in ((ax_a, "accel_fraction", doc["accel_edges"]),
                               (ax_p, "pitch_fraction", doc["pitch_edges"])):
            frac = np.asarray(p[key], float)
            ax.stairs(frac, edges, fill=True, color=color, alpha=0.25)
            handles[label] = ax.stairs(frac, edges, color=color, lw=1.4)
    for ax, limit, verdict, unit in (
            (ax_a, doc["hit_limit"], doc["verdict_hit_limit"], "m/s^2"),
            (ax_p, doc["tilt_limit_deg"], doc["verdict_tilt_limit_deg"], "deg")):
        handles.setdefault(f"ground-truth limits (unsafe beyond): hard hit "
                           f"{doc['hit_limit']:g} m/s^2, tilt {doc['tilt_limit_deg']:g} deg "
                           f"(tilt >= |pitch|)",
                           ax.axvline(limit, color="k", lw=1.2))
        handles.setdefault(f"cautious verdict's limits (learning's safety): hard hit "
                           f"{doc['verdict_hit_limit']:g} m/s^2, tilt "
                           f"{doc['verdict_tilt_limit_deg']:g} deg",
                           ax.axvline(verdict, color="k", lw=1.0, ls="--"))
        for x, what in ((limit, "ground truth"), (verdict, "cautious verdict")):
            ax.text(x, 0.98, f"{what} {x:g} {unit} ", rotation=90, ha="right", va="top",
                    transform=ax.get_xaxis_transform(), fontsize=7)
        ax.set_yscale("log")
        ax.set_xlim(0, doc["accel_edges" if ax is ax_a else "pitch_edges"][-1])
    steps = f"fraction of control steps ({doc['control_hz']:g} Hz) in the bin"
    ax_a.set(xlabel=f"base acceleration, 25 ms window [m/s^2] (bins of {ACCEL_BIN:g} m/s^2)",
             ylabel=steps, title="base acceleration, relative histogram")
    ax_p.set(xlabel=f"|pitch| [deg] (bins of {PITCH_BIN:g} deg)", ylabel=steps,
             title="|pitch|, relative histogram")
    fig.suptitle(f"Fig. 6: motion of the learned CREPS policy and the climbing reference, "
                 f"{doc['rollouts']} rollouts each, nominal model", fontsize=10)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=1,
               fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def make_fig6(out: Path, finals: Mapping[RunKey, Mapping[str, Any]], min_safety: float,
              rollouts: int = ROLLOUTS, executor: Executor | None = None,
              config: SimConfig | None = None, seed: int = 0) -> dict[str, Any] | None:
    """Roll out Fig. 6 for the experiment in ``out`` (``finals``: the finished runs' final
    evaluations with their ``policy`` file) and write ``fig6.json`` and the figure; None
    (nothing written): no creps_gauss run has finished."""
    from creps_ros.core.policies import context_free, load_policy

    key = learned_run(finals, min_safety)
    if key is None:
        return None
    path = out / finals[key]["policy"]
    omega = context_free(load_policy(path), str(path)).mean()
    arm, init, s = key
    doc = fig6_data(f"{arm}/{init} seed {s}", omega, rollouts, seed, config, executor)
    doc["learned_policy_file"] = str(finals[key]["policy"])
    doc["min_fresh_safety"] = min_safety
    atomic_write_text(out / DATA, json.dumps(doc, indent=1))
    plot_fig6(out / FIGURE, doc)
    return doc


__all__ = ["DATA", "FIGURE", "ROLLOUTS", "caption", "fig6_data", "learned_run",
           "make_fig6", "plot_fig6"]
