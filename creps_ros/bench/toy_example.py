"""The paper's toy example (Fig. 2) over many seeds: feasibility and new-sample safety.

    python -m creps_ros.bench.toy_example [--seeds 100]

1000 samples from q = N(0.3, var 0.3), reward -omega^2 (maximal at 0), safe for
omega > 0.5, minimum expected safety 0.6. For each epsilon, prints how often the
update is feasible, the reweighted safety (what the dual promises) and the safety
of fresh samples from the Gaussian refitted to the weights (what the next
iteration gets) — they differ because a Gaussian cannot follow the weights'
sharp edge at omega = 0.5.
"""

from __future__ import annotations

import argparse

import numpy as np

from creps_ros.core.problems import paper_toy_update


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100)
    args = parser.parse_args(argv)
    print(f"paper toy example, {args.seeds} seeds, N = 1000, min expected safety 0.6")
    print(f"{'epsilon':>7} {'feasible':>9} {'reweighted safety':>18} {'fresh-sample safety':>20} "
          f"{'max KL':>7} {'refit mean/var':>15}")
    for eps in (0.1, 0.15, 0.2):
        rows = [paper_toy_update(s, eps) for s in range(args.seeds)]
        feas = [r for r in rows if r["feasible"]]
        rw = np.array([r["reweighted"] for r in rows])
        fr = np.array([r["fresh"] for r in rows])
        print(f"{eps:>7} {len(feas):>5}/{args.seeds:<3} {rw.mean():>12.4f} ± {rw.std():.3f} "
              f"{fr.mean():>14.4f} ± {fr.std():.3f} {max(r['kl'] for r in rows):>7.4f} "
              f"{np.mean([r['mean'] for r in rows]):>7.3f}/{np.mean([r['var'] for r in rows]):.3f}")


if __name__ == "__main__":
    main()
