"""Learning curves as the paper's Figs. 4-5 (mean reward and mean safety per iteration), the
real phase's batches, and the motion histograms of Fig. 6."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.sim.motion import MotionSample

__all__ = ["plot_learning_curves", "plot_motion", "plot_real_phase"]


def plot_learning_curves(rows: Sequence[dict[str, Any]], bound: float, path: Path,
                         title: str | None = None) -> None:
    """One PNG: reward and safety per iteration, batch mean and CREPS-weighted, the safety
    bound, and infeasible updates shaded.

    ``rows`` are update summaries (``IterationRecord.as_dict()``, or the learner's logged
    updates): iteration, mean_reward, expected_reward, mean_constraints,
    expected_constraints, feasible.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    it = [r["iteration"] for r in rows]
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 4))
    ax_r.plot(it, [r["mean_reward"] for r in rows], "o-", label="batch mean")
    ax_r.plot(it, [r["expected_reward"] for r in rows], "s--", label="CREPS-weighted")
    ax_r.set(xlabel="iteration", ylabel="reward", title="Mean reward")
    ax_r.legend()
    ax_s.plot(it, [r["mean_constraints"][0] for r in rows], "o-", label="batch mean")
    ax_s.plot(it, [r["expected_constraints"][0] for r in rows], "s--", label="CREPS-weighted")
    ax_s.axhline(bound, color="k", lw=0.8, ls=":", label=f"bound {bound:g}")
    for r in rows:
        if not r.get("feasible", True):
            ax_s.axvspan(r["iteration"] - 0.4, r["iteration"] + 0.4, color="0.9", lw=0)
    ax_s.set(xlabel="iteration (grey: infeasible update)", ylabel="safety", ylim=(-0.02, 1.02),
             title="Mean safety")
    ax_s.legend(loc="lower right")
    for ax in (ax_r, ax_s):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_real_phase(batches: Sequence[dict[str, Any]], bound: float, path: Path,
                    title: str | None = None) -> None:
    """One PNG of the real phase: every episode's reward per batch with the batch mean +-
    std, and each batch's fraction of safe episodes against the bound.

    ``batches``: ``label`` (x tick), ``rewards`` (one per episode) and ``safe`` (0/1 per
    episode) each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 4))
    xs = np.arange(len(batches))
    for x, b in zip(xs, batches, strict=True):
        r = np.asarray(b["rewards"], dtype=float)
        ax_r.plot(np.full(len(r), x) + np.linspace(-0.15, 0.15, len(r)), r, ".", color="0.6")
        if len(r):
            ax_r.errorbar(x, r.mean(), yerr=r.std(), fmt="o", color="C0", capsize=4)
    ax_r.plot(xs, [np.mean(b["rewards"]) if len(b["rewards"]) else np.nan for b in batches],
              "-", color="C0", label="mean +- std (grey: episodes)")
    ax_r.set(ylabel="reward on the robot", title="Real-phase reward")
    ax_r.legend(loc="lower right")
    ax_s.plot(xs, [np.mean(b["safe"]) if len(b["safe"]) else np.nan for b in batches], "o-",
              label="safe episodes")
    ax_s.axhline(bound, color="k", lw=0.8, ls=":", label=f"bound {bound:g}")
    ax_s.set(ylabel="fraction safe", ylim=(-0.02, 1.02), title="Safety on the robot")
    ax_s.legend(loc="lower right")
    for ax in (ax_r, ax_s):
        ax.set_xticks(xs, [b["label"] for b in batches])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_motion(path: Path, samples: Sequence[MotionSample], hit_limit: float,
                title: str = "") -> None:
    """Density histograms of base acceleration and |pitch|, one line per policy, with the
    ground-truth hard-hit limit marked; written as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    top = max(hit_limit * 1.1, max(float(s.base_accel.max()) for s in samples))
    bins_a = np.linspace(0.0, top, 60)
    bins_p = np.linspace(0.0, max(float(np.abs(s.pitch_deg).max()) for s in samples) + 1, 60)
    for s in samples:
        label = f"{s.name} ({s.safe}/{s.rollouts} safe, {s.crossed} crossed)"
        axes[0].hist(s.base_accel, bins=bins_a, density=True, histtype="step", lw=1.5,
                     label=label)
        axes[1].hist(np.abs(s.pitch_deg), bins=bins_p, density=True, histtype="step",
                     lw=1.5, label=label)
    axes[0].axvline(hit_limit, color="k", ls=":", lw=1)
    axes[0].set(xlabel="base acceleration, 25 ms window [m/s^2]", ylabel="density (log)",
                yscale="log", title="base acceleration")
    axes[1].set(xlabel="|pitch| [deg]", ylabel="density (log)", yscale="log",
                title="pitch")
    axes[1].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
