"""How hard a policy moves the robot (the paper's Fig. 6): the distribution of the base
acceleration and the pitch over complete traversals.

Each policy runs ``rollouts`` times in one model (seeds ``seed``, ``seed + 1``, ...), each
rollout until it is clear of the obstacle and steady, stalled, or at the end of the
episode (early termination: a traversal, not the flat driving after it). The samples are
those of the control steps after the placement transient (``safety.settle``): the base
acceleration the hard-hit detector sees (the largest windowed value within the control
step) and the true pitch. A policy is compared with a reference by the tails of the two
distributions, which do not depend on how long a traversal takes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from creps_ros.sim.cautious import VariantTask, run_variant
from creps_ros.sim.config import SimConfig, load_config
from creps_ros.sim.episode import RolloutResult, Termination
from creps_ros.sim.executors import Executor, SerialExecutor

#: the quantiles reported of each distribution
QUANTILES = (0.5, 0.95, 0.99)


@dataclass(frozen=True)
class MotionSample:
    """The motion of one policy over its rollouts."""

    name: str
    omegas: tuple[tuple[float, ...], ...]
    #: windowed base acceleration per control step [m/s^2], all rollouts in order
    base_accel: np.ndarray
    #: true pitch per control step [deg] (REP-103: positive = nose down)
    pitch_deg: np.ndarray
    rollouts: int
    safe: int
    crossed: int
    mean_reward: float

    def figures(self) -> dict[str, float]:
        """Quantiles and maxima of |acceleration| and |pitch| (``accel_p99``, ``pitch_max``...)."""
        out: dict[str, float] = {}
        for key, values in (("accel", self.base_accel), ("pitch", np.abs(self.pitch_deg))):
            for q in QUANTILES:
                out[f"{key}_p{round(100 * q)}"] = float(np.quantile(values, q))
            out[f"{key}_max"] = float(values.max())
        return out


def sample_motion(name: str, omegas: Sequence[Sequence[float]], rollouts: int = 10,
                  config: SimConfig | None = None, seed: int = 0,
                  executor: Executor | None = None) -> MotionSample:
    """Roll out ``rollouts`` times, cycling through ``omegas`` (e.g. the final means of
    several learning runs, or one policy), rollout ``k`` with episode seed ``seed + k``."""
    if rollouts < 1 or not omegas:
        raise ValueError("need at least one rollout and one policy")
    cfg = config if config is not None else load_config()
    cfg = cfg.replace(episode={"early_termination": True})
    pols = tuple(tuple(float(x) for x in np.asarray(w, dtype=float).reshape(6))
                 for w in omegas)
    tasks = [VariantTask(pols[k % len(pols)], seed + k, cfg) for k in range(rollouts)]
    ex = executor if executor is not None else SerialExecutor()
    results: list[RolloutResult] = ex.map(run_variant, tasks)
    settle = cfg.safety.settle
    accel, pitch = [], []
    for r in results:
        keep = r.traces["time"] >= settle
        accel.append(r.traces["base_accel"][keep])
        pitch.append(np.degrees(r.traces["pitch"][keep]))
    return MotionSample(
        name=name, omegas=pols, base_accel=np.concatenate(accel),
        pitch_deg=np.concatenate(pitch), rollouts=rollouts,
        safe=sum(1 for r in results if r.safe),
        crossed=sum(1 for r in results if r.terminated == Termination.CLEAR),
        mean_reward=float(np.mean([r.reward for r in results])),
    )
