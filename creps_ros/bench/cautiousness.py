"""How cautious is the cautious verdict?  ``python -m creps_ros.bench.cautiousness``.

For N random policies (seeded), the cautious verdict (``cautious`` in config/sim.yaml, run
as the gate runs it: ``stop_on_unsafe``) is compared with the ground truth of ``--draws``
fresh models drawn uniformly *inside* the ``uncertainty`` ranges (friction, mass, centre
of mass, noise stds, delay, plus a fresh start pose), judged with the ground-truth
thresholds.  A policy is truly unsafe if any draw is unsafe.

* false safe: the verdict says safe, some draw is unsafe (the goal is zero);
* false unsafe: the verdict says unsafe, every draw is safe (the price of caution).

Policies: omega ~ N(mean, diag(std^2)) -- by default wider than the learner's initial
distribution (config/creps.yaml), so that unsafe policies are common enough to count.
All rollouts (verdict variants and draws) go to one executor batch.  ``--json`` keeps
every policy's record for a closer look at the misses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict

import numpy as np

from creps_ros.sim.cautious import VariantTask, draw_variant, plan_verdict, run_variant
from creps_ros.sim.config import load_config
from creps_ros.sim.executors import EXECUTOR_KINDS, make_executor

DEFAULT_STD = (2.0, 4.0, 0.6, 2.0, 4.0, 0.6)


def _floats(text: str) -> tuple[float, ...]:
    vals = tuple(float(v) for v in text.split(","))
    if len(vals) != 6:
        raise argparse.ArgumentTypeError("need 6 comma-separated numbers")
    return vals


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", type=int, default=20, help="number of random policies")
    ap.add_argument("--draws", type=int, default=3, help="fresh models per policy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mean", type=_floats, default=(0.0,) * 6)
    ap.add_argument("--std", type=_floats, default=DEFAULT_STD)
    ap.add_argument("--executor", choices=EXECUTOR_KINDS, default="process")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--design", default=None, help="variant design (default: config)")
    ap.add_argument("--threshold-scale", type=float, default=None)
    ap.add_argument("--json", default=None, help="write per-policy records here")
    args = ap.parse_args(argv)

    cfg = load_config()
    rng = np.random.default_rng(args.seed)
    omegas = rng.normal(args.mean, args.std, size=(args.policies, 6))
    plans = [plan_verdict(w, seed=i, config=cfg, design=args.design,
                          threshold_scale=args.threshold_scale, stop_on_unsafe=True)
             for i, w in enumerate(omegas)]
    truth_cfg = cfg.replace(episode={"stop_on_unsafe": True})
    draws, draw_tasks = [], []
    for i, w in enumerate(omegas):
        row = []
        for j in range(args.draws):
            drng = np.random.default_rng([args.seed, 7919, i, j])
            v = draw_variant(cfg, drng, name=f"draw{j}")
            row.append(v)
            draw_tasks.append(VariantTask(tuple(float(x) for x in w),
                                          int(drng.integers(2**31)), v.apply(truth_cfg)))
        draws.append(row)
    tasks = [t for p in plans for t in p.tasks] + draw_tasks
    n_var = len(plans[0].tasks) if plans else 0
    print(f"{args.policies} policies x ({n_var} variants + {args.draws} draws) = "
          f"{len(tasks)} rollouts, {args.executor} x {args.workers}", file=sys.stderr)
    t0 = time.perf_counter()
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.perf_counter()
        if done == total or now - last[0] > 30.0:
            last[0] = now
            print(f"  {done}/{total} rollouts, {now - t0:.0f} s", file=sys.stderr, flush=True)

    with make_executor(args.executor, workers=args.workers) as ex:
        results = ex.map(run_variant, tasks, progress=progress)
    wall = time.perf_counter() - t0
    verdict_results, draw_results = results[:n_var * len(plans)], results[n_var * len(plans):]

    records = []
    counts = {"policies": args.policies, "cautious_safe": 0, "cautious_unsafe": 0,
              "truly_unsafe": 0, "false_safe": 0, "false_unsafe": 0}
    for i, p in enumerate(plans):
        v = p.verdict(verdict_results[i * n_var:(i + 1) * n_var])
        dres = draw_results[i * args.draws:(i + 1) * args.draws]
        truly_unsafe = any(not r.safe for r in dres)
        counts["cautious_safe" if v.safe else "cautious_unsafe"] += 1
        counts["truly_unsafe"] += int(truly_unsafe)
        false_safe = v.safe and truly_unsafe
        false_unsafe = (not v.safe) and not truly_unsafe
        counts["false_safe"] += int(false_safe)
        counts["false_unsafe"] += int(false_unsafe)
        records.append({
            "index": i,
            "omega": [float(x) for x in omegas[i]],
            "cautious_safe": v.safe,
            "failing_variant": v.failing_variant,
            "first_unsafe": None if v.first_unsafe is None else asdict(v.first_unsafe),
            "margins": v.margins,
            "cautious_reward": v.reward,
            "variant_peaks": [r.peaks for r in v.results],
            "draws": [{"variant": asdict(d), "safe": r.safe, "reward": r.reward,
                       "first_unsafe": None if r.first_unsafe is None else asdict(r.first_unsafe),
                       "peaks": r.peaks} for d, r in zip(draws[i], dres, strict=True)],
            "false_safe": false_safe,
            "false_unsafe": false_unsafe,
        })
    n = max(1, args.policies)
    n_safe = max(1, counts["cautious_safe"])
    n_truly_safe = max(1, args.policies - counts["truly_unsafe"])
    scale = cfg.cautious.threshold_scale if args.threshold_scale is None else args.threshold_scale
    print(f"policies {args.policies}, draws per policy {args.draws}, design "
          f"{args.design or cfg.cautious.design} ({n_var} variants), threshold scale {scale}")
    print(f"cautious verdict: {counts['cautious_safe']} safe, {counts['cautious_unsafe']} unsafe;"
          f" truly unsafe (some draw unsafe): {counts['truly_unsafe']}")
    print(f"false safe:   {counts['false_safe']:4d} = {counts['false_safe'] / n:.1%} of policies"
          f" ({counts['false_safe'] / n_safe:.1%} of the verdicts 'safe')")
    print(f"false unsafe: {counts['false_unsafe']:4d} = {counts['false_unsafe'] / n:.1%} of "
          f"policies ({counts['false_unsafe'] / n_truly_safe:.1%} of the truly safe)")
    print(f"wall {wall:.0f} s for {len(tasks)} rollouts ({wall / max(1, len(tasks)):.2f} s each "
          f"on {args.workers} workers)")
    for r in records:
        if r["false_safe"]:
            bad = [d for d in r["draws"] if not d["safe"]]
            print(f"  false safe #{r['index']}: omega {np.round(r['omega'], 2).tolist()}, "
                  f"margins {({k: round(x, 2) for k, x in r['margins'].items()})}, draw "
                  f"{bad[0]['first_unsafe']}")
    summary = {"counts": counts, "wall": wall, "args": vars(args)}
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"summary": summary, "records": records}, fh, indent=1)
    return summary


if __name__ == "__main__":
    main()
