"""The learner's logic without ROS: propose, record, update, simulate — persisted.

Two phases, as in the paper (section IV-C):

* **simulation phase** — Algorithm 1 against a batch rollout function (the
  cautious simulator); the policy and a summary are persisted after every
  iteration, so an interrupted run resumes at the last completed iteration;
* **real phase** — candidates are proposed one at a time, gated, run on the
  robot and recorded; :meth:`Learner.update` runs CREPS on the *real* episodes
  recorded since the last update only (the paper: simulated rewards may be
  biased and are never mixed in).

Every change goes to the :class:`~creps_ros.learning.store.LearnerStore` before
the call returns; the RNG state is stored too, so a restarted learner neither
repeats nor skips candidates.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from creps_ros.core.creps import solve
from creps_ros.core.policies import load_policy
from creps_ros.core.search import (
    BatchRollout,
    ConstrainedREPS,
    CrepsSettings,
    IterationRecord,
    refit,
)
from creps_ros.core.search import run as run_creps
from creps_ros.learning.store import LearnerStore


@dataclass(frozen=True)
class EpisodeRecord:
    episode_id: int
    candidate_id: str
    omega: list[float]
    reward: float
    constraints: list[float]
    source: str                      # "real" or "sim"
    iteration: int
    wall_time: float
    verdict: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class Learner:
    """Upper-level policy + episode dataset in a state directory (resumes if present)."""

    def __init__(self, store: LearnerStore, settings: CrepsSettings, initial_policy,
                 seed: int) -> None:
        self.store = store
        self.settings = settings
        meta = store.read_json(store.meta_path)
        if meta is None:
            self.policy = initial_policy
            self.rng = np.random.default_rng(seed)
            self.iteration = 0
            self.next_episode_id = 0
            self.next_candidate = 0
            self.last_update_episode = -1
            self.resumed = False
            self._save_policy()
            self._save_meta()
        else:
            self.policy = load_policy(store.policy_path)
            self.rng = np.random.default_rng()
            self.rng.bit_generator.state = meta["rng_state"]
            self.iteration = int(meta["iteration"])
            self.next_episode_id = int(meta["next_episode_id"])
            self.next_candidate = int(meta["next_candidate"])
            self.last_update_episode = int(meta["last_update_episode"])
            self.resumed = True
        store.repair_jsonl(store.episodes_path)
        self.episodes = [EpisodeRecord(**r) for r in store.read_jsonl(store.episodes_path)]
        if self.episodes:
            self.next_episode_id = max(self.next_episode_id,
                                       self.episodes[-1].episode_id + 1)

    # ------------------------------------------------------------------ persistence

    def _save_policy(self) -> None:
        self.policy.save(self.store.policy_path)

    def _save_meta(self) -> None:
        self.store.write_json(self.store.meta_path, {
            "iteration": self.iteration, "next_episode_id": self.next_episode_id,
            "next_candidate": self.next_candidate,
            "last_update_episode": self.last_update_episode,
            "rng_state": self.rng.bit_generator.state})

    # ------------------------------------------------------------------ real phase

    def propose(self) -> tuple[str, np.ndarray]:
        """Draw one candidate from the current policy (persisted before returning)."""
        omega = self.policy.sample(self.rng, n=1)[0]
        cid = f"it{self.iteration}-c{self.next_candidate}"
        self.next_candidate += 1
        self._save_meta()
        return cid, omega

    def record_episode(self, candidate_id: str, omega: np.ndarray, reward: float,
                       constraints: list[float], source: str = "real",
                       verdict: dict | None = None, extra: dict | None = None
                       ) -> EpisodeRecord:
        values = [float(reward), *map(float, constraints), *map(float, omega)]
        if not all(np.isfinite(values)):
            raise ValueError(f"episode values must be finite: reward={reward}, "
                             f"constraints={constraints}, omega={list(omega)}")
        if len(constraints) != len(self.settings.min_expected):
            raise ValueError(f"expected {len(self.settings.min_expected)} constraint values, "
                             f"got {len(constraints)}")
        rec = EpisodeRecord(
            episode_id=self.next_episode_id, candidate_id=candidate_id,
            omega=[float(v) for v in omega], reward=float(reward),
            constraints=[float(c) for c in constraints], source=source,
            iteration=self.iteration, wall_time=time.time(), verdict=verdict,
            extra=extra or {})
        self.store.append_jsonl(self.store.episodes_path, asdict(rec))
        self.episodes.append(rec)
        self.next_episode_id += 1
        self._save_meta()
        return rec

    def pending_real_episodes(self) -> list[EpisodeRecord]:
        return [e for e in self.episodes
                if e.source == "real" and e.episode_id > self.last_update_episode]

    def update(self, min_episodes: int = 2) -> dict[str, Any]:
        """CREPS on the real episodes since the last update; persists the new policy."""
        eps = self.pending_real_episodes()
        if len(eps) < min_episodes:
            raise ValueError(f"an update needs at least {min_episodes} real episodes since the "
                             f"last update, have {len(eps)}")
        omegas = np.array([e.omega for e in eps])
        rewards = np.array([e.reward for e in eps])
        cons = np.array([e.constraints for e in eps])
        result = solve(rewards, cons, epsilon=self.settings.epsilon,
                       min_expected=np.asarray(self.settings.min_expected),
                       options=self.settings.solver)
        old_mean = np.asarray(self.policy.mean()).tolist()
        # the episodes were sampled from the current policy (this iteration's candidates)
        self.policy, policy_kl, step = refit(self.policy, omegas, result.weights, None,
                                             self.policy.log_density(omegas), self.settings)
        summary = {
            "kind": "real", "iteration": self.iteration, "n_episodes": len(eps),
            "episode_ids": [e.episode_id for e in eps],
            "mean_reward": float(rewards.mean()), "mean_constraints": cons.mean(0).tolist(),
            "expected_reward": result.expected_reward,
            "expected_constraints": result.expected_constraints.tolist(), "kl": result.kl,
            "policy_kl": policy_kl, "policy_step": step,
            "feasible": result.feasible, "status": result.status,
            "old_mean": old_mean, "new_mean": np.asarray(self.policy.mean()).tolist(),
            "wall_time": time.time()}
        self._save_policy()
        self.store.append_jsonl(self.store.updates_path, summary)
        self.last_update_episode = eps[-1].episode_id
        self.iteration += 1
        self.next_candidate = 0
        self._save_meta()
        return summary

    # ------------------------------------------------------------------ sim phase

    def learn_in_sim(self, rollout: BatchRollout, n_iterations: int,
                     callback: Callable[[IterationRecord], None] | None = None,
                     should_stop: Callable[[], bool] | None = None) -> list[IterationRecord]:
        """Algorithm 1 in simulation; persists after every iteration."""
        search = ConstrainedREPS(self.policy, self.settings, self.rng)
        records = []

        def after_iteration(rec: IterationRecord) -> None:
            self.policy = search.policy
            self.iteration += 1
            self._save_policy()
            d = rec.as_dict()
            d.update(kind="sim", wall_time=time.time())
            self.store.append_jsonl(self.store.updates_path, d)
            self.last_update_episode = self.next_episode_id - 1  # real data predates policy
            self._save_meta()
            records.append(rec)
            if callback is not None:
                callback(rec)

        for _ in range(n_iterations):
            if should_stop is not None and should_stop():
                break
            run_creps(search, rollout, 1, after_iteration)
        return records
