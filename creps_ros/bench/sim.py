"""Simulator benchmark: ``python -m creps_ros.bench.sim``.

Prints physics steps per second and simulated seconds per wall second of the climbing
reference episode, the wall time of one 30 s rollout with and without early
termination (climbing, stalled and tipped-over policies), and the wall time of one
cautious verdict (all variants of ``cautious.design``) with 1 worker (serial) and with a
2-worker process pool (pool start-up excluded: a gate keeps its pool), as a learner
(``stop_on_unsafe`` off) and as the gate (on).  Run it on an otherwise idle machine, the
figures scale with the free CPU.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from creps_ros.sim.cautious import evaluate_cautious
from creps_ros.sim.config import load_config
from creps_ros.sim.episode import RolloutResult, rollout
from creps_ros.sim.executors import make_executor

POLICIES = {
    "climb": np.array([0.0, 3.0, 0.5, 0.0, 0.0, 0.0]),
    "stall": np.zeros(6),
    "tip_over": np.array([-3.0, 0.0, 0.6, -3.0, 0.0, 0.0]),
}


def _timed(omega: np.ndarray, early: bool, repeat: int) -> tuple[float, RolloutResult]:
    """Best wall time of ``repeat`` identical (deterministic) rollouts, and the result."""
    cfg = load_config()
    walls = []
    for _ in range(repeat):
        w0 = time.perf_counter()
        res = rollout(omega, seed=0, config=cfg, early_termination=early)
        walls.append(time.perf_counter() - w0)
    return min(walls), res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="runs per case (best is shown)")
    ap.add_argument("--no-rollouts", action="store_true", help="only the verdict timings")
    ap.add_argument("--no-verdicts", action="store_true", help="only the rollout timings")
    args = ap.parse_args(argv)
    cfg = load_config()
    rate = cfg.physics.rate_hz
    print(f"physics {rate:.0f} Hz, {cfg.physics.solver_iterations} solver iterations, "
          f"control {cfg.episode.control_hz:.0f} Hz, episode {cfg.episode.duration:.0f} s")
    if not args.no_rollouts:
        _rollouts(args.repeat, rate)
    if not args.no_verdicts:
        _verdicts(args.repeat)


def _verdicts(repeat: int) -> None:
    """Wall time of one cautious verdict, serial and on a 2-worker pool."""
    cfg = load_config()
    print(f"cautious verdict, design {cfg.cautious.design}, thresholds x "
          f"{cfg.cautious.threshold_scale}")
    print(f"{'policy':10s} {'gate':>5s} {'safe':>5s} {'reward':>7s} {'1 worker [s]':>13s} "
          f"{'2 workers [s]':>14s} {'rollouts [s]':>13s}")
    with make_executor("process", workers=2) as pool:
        pool.map(abs, [0, 1])  # workers up
        for name, omega in POLICIES.items():
            for gate in (False, True):
                best: dict[str, float] = {}
                for label, ex in (("1", None), ("2", pool)):
                    walls = []
                    for _ in range(repeat):
                        v = evaluate_cautious(omega, ex, seed=0, config=cfg,
                                              stop_on_unsafe=gate)
                        walls.append(v.wall_time)
                    best[label] = min(walls)
                print(f"{name:10s} {str(gate):>5s} {str(v.safe):>5s} {v.reward:7.3f} "
                      f"{best['1']:13.2f} {best['2']:14.2f} {v.rollout_time:13.2f}")


def _rollouts(repeat: int, rate: float) -> None:
    wall, res = _timed(POLICIES["climb"], early=False, repeat=repeat)
    steps = res.sim_time * rate
    print(f"climbing episode, full: {steps / wall:,.0f} physics steps/s, "
          f"{res.sim_time / wall:.1f} simulated s per wall s")
    print(f"{'policy':10s} {'reward':>7s} {'safe':>5s} {'full [s]':>9s} {'early [s]':>10s} "
          f"{'stopped at':>11s}")
    for name, omega in POLICIES.items():
        w_full, r_full = _timed(omega, early=False, repeat=repeat)
        w_et, r_et = _timed(omega, early=True, repeat=repeat)
        print(f"{name:10s} {r_full.reward:7.3f} {str(r_full.safe):>5s} {w_full:9.2f} "
              f"{w_et:10.2f} {r_et.sim_time:8.1f} s ({r_et.terminated})")


if __name__ == "__main__":
    main()
