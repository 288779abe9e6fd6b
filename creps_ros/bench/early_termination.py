"""Early-terminated vs full episodes of random policies.

    python -m creps_ros.bench.early_termination [--policies 60] [--workers 2]

Early termination (``episode.early_termination``) must give the same reward (within
0.01), safety and first unsafe event as the full 30 s episode.  The regression test
(test/sim/test_early_termination.py) checks a handful of hand-picked policies; this
benchmark checks random ones, each in the nominal model and in one variant of the
cautious design (friction, mass, centre of mass, sensor noise, delay), and prints every
mismatch, the largest reward difference and the wall time saved.

Policies are drawn from N(0, diag(std^2)) with the demo's initial spread, where most
policies stall or grind at the pallet face: the hard cases for a stall criterion.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from creps_ros.sim.cautious import variant_design
from creps_ros.sim.config import load_config
from creps_ros.sim.executors import make_executor

STD = (1.0, 1.0, 0.5, 1.0, 1.0, 0.5)
TOLERANCE = 0.01


def compare(task: tuple[int, tuple[float, ...], int]) -> dict:
    """Full and early-terminated rollout of one (seed, omega, variant index or -1)."""
    from creps_ros.sim.episode import rollout

    seed, omega, vi = task
    cfg = load_config()
    if vi >= 0:
        cfg = variant_design(cfg)[vi].apply(cfg)
    w0 = time.perf_counter()
    full = rollout(omega, seed=seed, config=cfg, early_termination=False)
    w1 = time.perf_counter()
    early = rollout(omega, seed=seed, config=cfg, early_termination=True)
    w2 = time.perf_counter()
    return {
        "seed": seed, "omega": omega, "variant": vi,
        "same": (early.safe == full.safe and early.first_unsafe == full.first_unsafe
                 and abs(early.reward - full.reward) <= TOLERANCE),
        "d_reward": early.reward - full.reward, "safe": full.safe,
        "terminated": early.terminated, "stopped_at": early.sim_time,
        "wall_full": w1 - w0, "wall_early": w2 - w1,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", type=int, default=60, help="random policies")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=7, help="seed of the policy draws")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n_variants = len(variant_design(load_config()))
    tasks = []
    for k in range(args.policies):
        omega = tuple(float(v) for v in rng.standard_normal(6) * np.asarray(STD))
        tasks.append((k, omega, -1))
        tasks.append((k, omega, int(rng.integers(n_variants))))
    print(f"{len(tasks)} episodes ({args.policies} random policies x nominal + one variant), "
          f"full vs early, tolerance {TOLERANCE} on the reward")
    with make_executor("process", workers=args.workers) as ex:
        out = ex.map(compare, tasks,
                     progress=lambda d, t: print(f"  {d}/{t}", end="\r", flush=True))
    print()
    bad = [o for o in out if not o["same"]]
    for o in bad:
        print(f"MISMATCH seed {o['seed']} variant {o['variant']} omega "
              f"{np.round(o['omega'], 3).tolist()}: dR {o['d_reward']:+.4f}, "
              f"stopped at {o['stopped_at']:.1f} s ({o['terminated']})")
    terms = [o["terminated"] or "full" for o in out]
    counts = {k: terms.count(k) for k in sorted(set(terms))}
    d = np.array([abs(o["d_reward"]) for o in out])
    full = sum(o["wall_full"] for o in out)
    early = sum(o["wall_early"] for o in out)
    print(f"mismatches: {len(bad)} of {len(out)}; max |dR| {d.max():.4f}, "
          f"99th percentile {np.percentile(d, 99):.4f}")
    print(f"early stops: {counts}")
    print(f"wall time per episode: full {full / len(out):.2f} s, early {early / len(out):.2f} s "
          f"({full / max(early, 1e-9):.1f}x)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
