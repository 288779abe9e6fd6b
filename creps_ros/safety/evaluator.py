"""The cautious simulator as the safety gate and the learner use it.

One object owns the simulator model (config + obstacle preset), the variant
design and a rollout executor (kept alive between calls so its workers stay
warm), and answers in the gate's terms (:class:`creps_ros.safety.gate.Evaluation`)
or, for the simulation phase of learning, as CREPS rewards and constraint vectors.
``model_id`` is a hash of everything that decides a verdict, so a certificate
names the model that issued it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from creps_ros.safety.gate import Evaluation
from creps_ros.sim.cautious import evaluate_cautious, evaluate_cautious_staged, plan_verdict
from creps_ros.sim.config import load_config
from creps_ros.sim.executors import Executor, make_executor
from creps_ros.sim.obstacles import obstacle_config


class CautiousEvaluator:
    def __init__(self, config_path: str | None = None, obstacle: str = "pallet",
                 executor: str = "process", workers: int | None = None,
                 ray_address: str | None = None, seed: int = 0) -> None:
        self.config = obstacle_config(obstacle, load_config(config_path))
        # the variants a verdict runs (the design, plus the nominal model if the reward
        # mode needs it): the waves order exactly these
        self.variants = plan_verdict(np.zeros(6), 0, self.config).variants
        self.n_variants = len(self.variants)
        self.seed = int(seed)
        self._batch_seed = int(seed)
        #: Per variant: how often it was the one that found a policy unsafe (learning's
        #: waves run the most frequent first, so unsafe samples stop early).
        self.failures = [0] * self.n_variants
        #: The verdicts of the last ``evaluate_batch`` (for benchmarks and reports).
        self.last_verdicts: list = []
        self.model_id = hashlib.sha256(
            repr((self.config, self.variants)).encode()).hexdigest()[:16]
        self._executor = make_executor(executor, workers, ray_address)

    @property
    def executor(self) -> Executor:
        """The rollout executor (its workers stay warm): for other rollouts of the same
        model, e.g. an experiment's final evaluation."""
        return self._executor

    @property
    def n_rollouts(self) -> int:
        """Variant rollouts a verdict may run (twice the variants with
        ``cautious.gate_perception``)."""
        return self.n_variants * (2 if self.config.cautious.gate_perception else 1)

    def evaluate(self, omega: np.ndarray,
                 progress: Callable[[int, int], None] | None = None) -> Evaluation:
        """The gate's question: is this policy safe in every variant? (stops at the first
        unsafe event of each variant: the verdict is known then).  With
        ``cautious.gate_perception`` a policy safe on the exact height runs every variant
        again on the octomap height, and must be safe there too.  ``progress(done,
        total)`` counts the variant rollouts finished of :attr:`n_rollouts`."""
        total = self.n_rollouts

        def counted(offset: int) -> Callable[[int, int], None] | None:
            if progress is None:
                return None
            return lambda done, _n: progress(offset + done, total)

        v = evaluate_cautious(omega, self._executor, self.seed, self.config,
                              stop_on_unsafe=True, progress=counted(0))
        verdicts = [(v, "")]
        if v.safe and self.config.cautious.gate_perception:
            verdicts.append((evaluate_cautious(omega, self._executor, self.seed, self.config,
                                               stop_on_unsafe=True, height_source="octomap",
                                               progress=counted(self.n_variants)),
                             " (octomap)"))
        failed = [(x, tag) for x, tag in verdicts if not x.safe]
        event, failing = None, None
        if failed:
            x, tag = failed[0]
            e = x.first_unsafe
            failing = f"{x.failing_variant}{tag}"
            event = f"{e.cause} at {e.time:.2f} s (value {e.value:.3g})"
        return Evaluation(
            safe=not failed, reward=min(float(x.reward) for x, _ in verdicts),
            constraints=tuple(float(c) for c in np.min([x.constraints for x, _ in verdicts],
                                                       axis=0)),
            failing_variant=failing, event=event,
            margins={k: max(float(x.margins[k]) for x, _ in verdicts) for k in v.margins})

    def evaluate_batch(self, omegas: Sequence[np.ndarray],
                       progress: Callable[[int, int], None] | None = None,
                       terrains: Sequence[dict[str, Any]] | None = None,
                       screen_stalls: bool | None = None,
                       learning_reward: str | None = None,
                       ) -> tuple[np.ndarray, np.ndarray]:
        """CREPS rewards and constraint vectors [safe, within limits] of many policies,
        each the cautious (worst-case) value; seeds continue from batch to batch.
        ``terrains``: per policy, ``terrain`` fields replacing the model's (the obstacle of
        a sample's context, e.g. ``{"kind": "step", "step_height": 0.1}``).

        The variants run in waves, the one that found most policies unsafe so far first.
        With ``learning_reward`` ``stop_at_unsafe`` (default: ``cautious.learning_reward``)
        a policy found unsafe runs no further variants (its safety is 0 whatever they
        give; its reward is the worst of the variants it ran, up to its event); with
        ``paper`` every variant runs to its end (see
        :func:`creps_ros.sim.cautious.evaluate_cautious_staged`).  With
        ``screen_stalls`` (default: ``cautious.screen_stalls``) a policy that stalls in a
        variant runs no further variants either, with safety 0."""
        seeds = list(range(self._batch_seed, self._batch_seed + len(omegas)))
        self._batch_seed += len(omegas)
        if terrains is not None and len(terrains) != len(omegas):
            raise ValueError(f"need one terrain per policy, got {len(terrains)} for "
                             f"{len(omegas)}")
        configs = None if terrains is None else [self.config.replace(terrain=dict(t))
                                                 for t in terrains]
        verdicts = evaluate_cautious_staged(
            list(omegas), self._executor, seeds, self.config, order=self.variant_order(),
            progress=progress, configs=configs,
            screen_stalls=self.config.cautious.screen_stalls if screen_stalls is None
            else bool(screen_stalls), learning_reward=learning_reward)
        self.last_verdicts = verdicts
        names = [v.name for v in self.variants]
        for v in verdicts:
            if v.failing_variant is not None:
                self.failures[names.index(v.failing_variant)] += 1
        rewards = np.array([v.reward for v in verdicts])
        cons = np.array([[1.0 if v.safe else 0.0, float(v.constraints[1])] for v in verdicts])
        return rewards, cons

    def state(self) -> dict[str, Any]:
        """What the next ``evaluate_batch`` depends on besides its policies: the seed
        counter and the failure counts that order the waves (to checkpoint a long run)."""
        return {"batch_seed": self._batch_seed, "failures": list(self.failures)}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state` (e.g. of a run that was interrupted)."""
        failures = [int(k) for k in state["failures"]]
        if len(failures) != self.n_variants:
            raise ValueError(f"failures: expected {self.n_variants} counts, got "
                             f"{len(failures)}")
        self._batch_seed, self.failures = int(state["batch_seed"]), failures

    def variant_order(self) -> list[int]:
        """Variant indices, most failures first (ties: design order)."""
        return sorted(range(self.n_variants), key=lambda k: (-self.failures[k], k))

    def close(self) -> None:
        self._executor.close()

    def __enter__(self) -> CautiousEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
