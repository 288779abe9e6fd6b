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

import dataclasses
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from creps_ros.core.search import (
    BatchRollout,
    ConstrainedREPS,
    CrepsSettings,
    IterationRecord,
    reward_noise_of,
)
from creps_ros.core.search import run as run_creps
from creps_ros.learning.candidate import Candidate, exact_omega, parse_candidate_id
from creps_ros.learning.store import LearnerState, LearnerStore, StateError


class StopPhase(Exception):
    """Raised by a simulation phase's rollout function to give up the iteration under way
    (a cancelled phase): it is not committed, the finished ones are kept."""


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
    #: why the episode was aborted (operator, watchdog, policy change, odometry), or None;
    #: an aborted episode uses up its candidate and never enters an update
    aborted: str | None = None


def crossing_rewards(episodes: list[EpisodeRecord]) -> list[float]:
    """Rewards of the episodes that crossed: those the clear stop ended (their record
    carries the distance counted for the time left, ``extra["extrapolated"]``)."""
    return [e.reward for e in episodes if e.extra.get("extrapolated") is not None]


def real_update_record(rec: IterationRecord, noise_source: str) -> dict[str, Any]:
    """What a real update did, for its summary, ``learner/progress`` and Table I: eta, the
    KL of the weights and of the policy, the mean shift in old-policy standard deviations,
    the noise figure used, whether the step was cut, and a line saying why."""
    r = rec.result
    if rec.step_cut:
        why = (f"small step: the rewards differ within their noise (std {rec.reward_noise:.3g}, "
               f"{noise_source}), so eta was held at its noise floor {rec.eta_floor:.3g} "
               f"(spending the KL bound would need "
               f"{r.extra.get('eta_unfloored', float('nan')):.3g}): weight KL {r.kl:.3g} of "
               f"{r.epsilon:g}, mean moved {rec.mean_shift:.2f} std")
    else:
        why = (f"full step: eta {r.eta:.3g} above its noise floor {rec.eta_floor:.3g} "
               f"(noise: {noise_source}): weight KL {r.kl:.3g} of {r.epsilon:g}, mean moved "
               f"{rec.mean_shift:.2f} std")
    return {"eta": r.eta, "weight_kl": r.kl, "policy_kl": rec.policy_kl,
            "mean_shift": rec.mean_shift, "reward_noise": rec.reward_noise,
            "noise_source": noise_source, "eta_floor": rec.eta_floor,
            "step_cut": rec.step_cut, "refit": rec.refit, "why": why}


class Learner:
    """Upper-level policy + episode dataset in a state directory (resumes if present).

    Every change is committed in one write of ``state.json`` before the call returns, and
    adopted in memory only once written; a failed write leaves the object refusing further
    changes (restart it: loading reconciles the logs with the last commit). Loading
    validates the directory and raises :class:`StateError` on anything inconsistent; the
    repairs it made (a partial last line dropped, say) are in :attr:`notes`.
    """

    def __init__(self, store: LearnerStore, settings: CrepsSettings, initial_policy,
                 seed: int, real_settings: CrepsSettings | None = None,
                 noise_from_crossings: bool = False) -> None:
        """``settings`` drive the simulation phase, ``real_settings`` (default: the same)
        the real phase's updates; ``noise_from_crossings``: each real update takes its
        episode-reward noise from the batch's crossing rewards (episodes the clear stop
        ended, :func:`crossing_rewards`)."""
        self.store = store
        self.settings = settings
        self.real_settings = settings if real_settings is None else real_settings
        self.noise_from_crossings = noise_from_crossings
        self._failed: str | None = None
        n_constraints = len(settings.min_expected)
        state, legacy = store.read_state()
        self.resumed = state is not None
        if state is None:
            policy = initial_policy
            rng = np.random.default_rng(seed)
            records = store.read_episodes(policy.n_params, n_constraints, None)
            next_id = records[-1]["episode_id"] + 1 if records else 0
            state = LearnerState(policy, rng.bit_generator.state, 0, next_id, 0, -1, 0)
        else:
            rng = np.random.default_rng()
            try:
                rng.bit_generator.state = state.rng_state
            except (TypeError, ValueError, KeyError) as exc:
                raise StateError(f"{store.state_path}: bad rng_state ({exc}); restore it "
                                 f"from a backup") from None
            # the earlier layout took the larger of its counter and the log's last id
            records = store.read_episodes(state.policy.n_params, n_constraints,
                                          None if legacy else state.next_episode_id)
            store.reconcile_updates(state)
        self.rng = rng
        self._adopt(state)
        self.episodes = [EpisodeRecord(**r) for r in records]
        if self.episodes and self.episodes[-1].episode_id >= self.next_episode_id:
            self.next_episode_id = self.episodes[-1].episode_id + 1
        self._commit()  # a new directory, a kept uncounted episode, the earlier layout
        store.drop_legacy_files()
        store.mark_history()

    @property
    def notes(self) -> list[str]:
        """What loading repaired, one line each (for the node's log)."""
        return list(self.store.notes)

    # ------------------------------------------------------------------ persistence

    def _adopt(self, state: LearnerState) -> None:
        self.policy = state.policy
        self.iteration = state.iteration
        self.next_episode_id = state.next_episode_id
        self.next_candidate = state.next_candidate
        self.last_update_episode = state.last_update_episode
        self.n_updates = state.n_updates
        self.last_update = state.last_update

    def _state(self, **changes: Any) -> LearnerState:
        fields = {"policy": self.policy, "rng_state": self.rng.bit_generator.state,
                  "iteration": self.iteration, "next_episode_id": self.next_episode_id,
                  "next_candidate": self.next_candidate,
                  "last_update_episode": self.last_update_episode,
                  "n_updates": self.n_updates, "last_update": self.last_update}
        fields.update(changes)
        return LearnerState(**fields)

    @property
    def failed(self) -> str | None:
        """Why the last write failed (None: every write so far landed); a failed learner
        refuses changes: load it again from its store (:class:`LearnerStore`) to go on
        from the committed state."""
        return self._failed

    def _check_usable(self) -> None:
        if self._failed is not None:
            raise StateError(f"{self.store.dir}: an earlier write failed ({self._failed}); "
                             f"restart the learner to reload the committed state")

    def _durable(self, action: Callable[[], None]) -> None:
        """Run one write; any failure leaves the learner refusing changes until reloaded
        (memory may be ahead of the disk, the disk never ahead of what loading repairs)."""
        try:
            action()
        except BaseException as exc:
            self._failed = f"{type(exc).__name__}: {exc}"
            raise

    def _commit(self, **changes: Any) -> None:
        """Write the state with ``changes`` (the commit point), then adopt it."""
        self._check_usable()
        state = self._state(**changes)
        self._durable(lambda: self.store.write_state(state))
        self._adopt(state)

    def _commit_update(self, summary: dict[str, Any], **changes: Any) -> None:
        """Commit an update (policy, counters and its summary at once), then log it."""
        summary["update_index"] = self.n_updates
        self._commit(n_updates=self.n_updates + 1, last_update=summary,
                     iteration=self.iteration + 1, **changes)
        self._durable(lambda: self.store.append_jsonl(self.store.updates_path, summary))

    # ------------------------------------------------------------------ real phase

    def propose(self) -> Candidate:
        """Draw one candidate from the current policy (persisted before returning),
        through the same search as the simulation phase and the update (:meth:`_search`)."""
        self._check_usable()
        (asked,) = self._search().ask(1)
        candidate = Candidate(self.iteration, self.next_candidate, exact_omega(asked.omega))
        self._commit(next_candidate=self.next_candidate + 1)
        return candidate

    def _search(self) -> ConstrainedREPS:
        """The real phase's search on the current policy and the learner's random stream:
        :meth:`propose` asks it for a candidate, :meth:`update` adds the episodes to it and
        updates (the simulation phase runs the same class). It holds nothing between calls
        (the state is the learner's), so it is made anew each time."""
        return ConstrainedREPS(self.policy, self.real_settings, self.rng)

    def check_candidate(self, candidate: Candidate | str) -> None:
        """Raise ValueError unless a real episode of ``candidate`` (or of a wire id, as a
        dataset keeps it) may be recorded: the candidate was drawn from the current policy
        (this iteration's ``propose``) and has no episode yet. A policy left active from
        before an update or run twice would otherwise enter an update as if it were a new
        draw from the current policy."""
        if isinstance(candidate, Candidate):
            candidate_id, iteration = candidate.id, candidate.iteration
        else:
            parsed = parse_candidate_id(candidate)
            candidate_id, iteration = candidate, None if parsed is None else parsed[0]
        if iteration != self.iteration:
            raise ValueError(f"{candidate_id} was not drawn from the current policy "
                             f"(iteration {self.iteration}): request a new policy")
        if any(e.candidate_id == candidate_id for e in self.episodes):
            raise ValueError(f"{candidate_id} already has an episode (one per candidate): "
                             f"request a new policy")

    def record_episode(self, candidate_id: str, omega: np.ndarray, reward: float,
                       constraints: list[float], source: str = "real",
                       verdict: dict | None = None, extra: dict | None = None,
                       aborted: str | None = None) -> EpisodeRecord:
        """Append one episode (``aborted``: why it does not count; its reward and
        constraints are then whatever was measured, kept for the record only)."""
        if source == "real":
            self.check_candidate(candidate_id)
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
            extra=extra or {}, aborted=aborted)
        self._check_usable()
        # the log line first: a crash before the commit leaves one uncounted, complete
        # record, which loading keeps; the commit is what acknowledges it
        self._durable(lambda: self.store.append_jsonl(self.store.episodes_path, asdict(rec)))
        self.episodes.append(rec)
        self._commit(next_episode_id=self.next_episode_id + 1)
        return rec

    def pending_real_episodes(self) -> list[EpisodeRecord]:
        return [e for e in self.episodes
                if e.source == "real" and e.episode_id > self.last_update_episode
                and e.aborted is None]

    def setting_refusal(self, speed: float, duration: float) -> str | None:
        """Why an episode driven at ``speed`` [m/s] for ``duration`` [s] must not join the
        real episodes since the last update, or None: a reward is the distance driven as a
        fraction of speed x duration, so episodes of one update share both."""
        for e in self.pending_real_episodes():
            s, d = e.extra.get("speed"), e.extra.get("duration")
            if s is not None and d is not None and (s, d) != (speed, duration):
                return (f"the episodes since the last update ran at {s:g} m/s for {d:g} s; "
                        f"this one would run at {speed:g} m/s for {duration:g} s (their "
                        f"rewards would not compare): call update first, or use the same")
        return None

    def update(self, min_episodes: int = 2) -> dict[str, Any]:
        """CREPS on the real episodes since the last update; the new policy, the counters
        and the summary are committed together, then the summary is logged."""
        self._check_usable()
        eps = self.pending_real_episodes()
        if len(eps) < min_episodes:
            raise ValueError(f"an update needs at least {min_episodes} real episodes since the "
                             f"last update, have {len(eps)}")
        old_mean = np.asarray(self.policy.mean()).tolist()
        old_cov = getattr(self.policy, "cov", None)
        old_std = None if old_cov is None else np.sqrt(np.diag(old_cov)).tolist()
        # the search the candidates were asked from: the episodes were sampled from the
        # current policy (this iteration's candidates), so they enter as its samples
        search = self._search()
        for e in eps:
            search.add(e.omega, e.reward, e.constraints)
        noise, source = self._reward_noise(eps)
        rec = search.update(noise)
        result, policy = rec.result, search.policy
        rewards = np.array([e.reward for e in eps])
        cons = np.array([e.constraints for e in eps])
        record = real_update_record(rec, source)
        summary = {
            "kind": "real", "iteration": self.iteration, "n_episodes": len(eps),
            "episode_ids": [e.episode_id for e in eps],
            "mean_reward": float(rewards.mean()), "mean_constraints": cons.mean(0).tolist(),
            "expected_reward": result.expected_reward,
            "expected_constraints": result.expected_constraints.tolist(), "kl": result.kl,
            "policy_kl": rec.policy_kl, "policy_step": rec.policy_step,
            "feasible": result.feasible, "status": result.status,
            "old_mean": old_mean, "old_std": old_std,
            "new_mean": np.asarray(policy.mean()).tolist(),
            **record, "wall_time": time.time()}
        self._commit_update(summary, policy=policy, next_candidate=0,
                            last_update_episode=eps[-1].episode_id)
        return summary

    def _reward_noise(self, eps: list[EpisodeRecord]) -> tuple[float | None, str]:
        """The noise figure for a real update and where it came from."""
        configured = self.real_settings.reward_noise
        if not self.noise_from_crossings:
            return None, (f"configured {configured:g}" if configured > 0 else "none")
        crossed = crossing_rewards(eps)
        noise = reward_noise_of(crossed)
        if noise is None:
            return 0.0, (f"none: {len(crossed)} crossing episode(s), an estimate needs 3 "
                         f"(the clear stop marks a crossing)")
        return noise, f"std of the batch's {len(crossed)} crossing rewards"

    # ------------------------------------------------------------------ sim phase

    def learn_in_sim(self, rollout: BatchRollout, n_iterations: int,
                     callback: Callable[[IterationRecord], None] | None = None,
                     should_stop: Callable[[], bool] | None = None,
                     n_samples: int | None = None) -> list[IterationRecord]:
        """Algorithm 1 in simulation; persists after every iteration.

        ``should_stop`` is asked before each iteration; ``rollout`` may raise
        :class:`StopPhase` to give up the iteration under way. Either way the phase ends
        with the finished iterations kept. ``n_samples``: rollouts per iteration (None:
        the settings' ``n_samples``)."""
        self._check_usable()
        settings = self.settings if n_samples is None else dataclasses.replace(
            self.settings, n_samples=int(n_samples))
        search = ConstrainedREPS(self.policy, settings, self.rng)
        records = []

        def after_iteration(rec: IterationRecord) -> None:
            d = rec.as_dict()
            d.update(kind="sim", wall_time=time.time())
            # real data predates the new policy: it is never pending after a sim iteration
            self._commit_update(d, policy=search.policy,
                                last_update_episode=self.next_episode_id - 1)
            records.append(rec)
            if callback is not None:
                callback(rec)

        for _ in range(n_iterations):
            if should_stop is not None and should_stop():
                break
            try:
                run_creps(search, rollout, 1, after_iteration)
            except StopPhase:
                break
        return records
