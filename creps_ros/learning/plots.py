"""Learning curves as the paper's Figs. 4-5: mean reward and mean safety per iteration."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["plot_learning_curves"]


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
