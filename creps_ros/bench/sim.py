"""Simulator benchmark: ``python -m creps_ros.bench.sim``.

Prints physics steps per second and simulated seconds per wall second of the climbing
reference episode, and the wall time of one 30 s rollout with and without early
termination (climbing, stalled and tipped-over policies).  One process, one core: run
it on an otherwise idle machine, the figures scale with the free CPU.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from creps_ros.sim.config import load_config
from creps_ros.sim.episode import RolloutResult, rollout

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
    args = ap.parse_args(argv)
    cfg = load_config()
    rate = cfg.physics.rate_hz
    print(f"physics {rate:.0f} Hz, {cfg.physics.solver_iterations} solver iterations, "
          f"control {cfg.episode.control_hz:.0f} Hz, episode {cfg.episode.duration:.0f} s")
    wall, res = _timed(POLICIES["climb"], early=False, repeat=args.repeat)
    steps = res.sim_time * rate
    print(f"climbing episode, full: {steps / wall:,.0f} physics steps/s, "
          f"{res.sim_time / wall:.1f} simulated s per wall s")
    print(f"{'policy':10s} {'reward':>7s} {'safe':>5s} {'full [s]':>9s} {'early [s]':>10s} "
          f"{'stopped at':>11s}")
    for name, omega in POLICIES.items():
        w_full, r_full = _timed(omega, early=False, repeat=args.repeat)
        w_et, r_et = _timed(omega, early=True, repeat=args.repeat)
        print(f"{name:10s} {r_full.reward:7.3f} {str(r_full.safe):>5s} {w_full:9.2f} "
              f"{w_et:10.2f} {r_et.sim_time:8.1f} s ({r_et.terminated})")


if __name__ == "__main__":
    main()
