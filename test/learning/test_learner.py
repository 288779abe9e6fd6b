"""Learner state: persisted after every change, resumes, never mixes sim into real updates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore, StateError

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)


def new_learner(path, seed=0) -> Learner:
    policy = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    return Learner(LearnerStore(path), SETTINGS, policy, seed)


def run_real_episodes(learner: Learner, n: int, seed: int = 0) -> None:
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    for _ in range(n):
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        r, c = problem.evaluate(omega[None], None, rng)
        learner.record_episode(cid, omega, float(r[0]), [1.0, float(c[0, 1])])


def test_update_changes_policy_and_persists(tmp_path):
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 10)
    before = learner.policy.mean().copy()
    summary = learner.update()
    assert summary["n_episodes"] == 10 and summary["kl"] <= 0.5 + 1e-6
    assert not np.allclose(learner.policy.mean(), before)
    again = new_learner(tmp_path)
    assert again.resumed
    np.testing.assert_array_equal(again.policy.mean(), learner.policy.mean())
    assert len(again.episodes) == 10 and again.pending_real_episodes() == []
    assert len(LearnerStore(tmp_path).read_jsonl(tmp_path / "updates.jsonl")) == 1


def test_restart_mid_run_loses_nothing_and_continues_the_random_stream(tmp_path):
    a = new_learner(tmp_path / "a")
    run_real_episodes(a, 4)
    a_next = [a.propose().omega for _ in range(3)]

    b = new_learner(tmp_path / "b")
    run_real_episodes(b, 4)
    del b  # "crash"
    b2 = new_learner(tmp_path / "b", seed=999)  # the seed is ignored on resume
    assert len(b2.pending_real_episodes()) == 4
    b_next = [b2.propose().omega for _ in range(3)]
    np.testing.assert_array_equal(np.array(a_next), np.array(b_next))


def test_truncated_last_line_is_skipped_and_repaired(tmp_path):
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 3)
    with open(tmp_path / "episodes.jsonl", "a") as fh:
        fh.write('{"episode_id": 3, "cand')  # killed mid-write
    again = new_learner(tmp_path)
    assert len(again.episodes) == 3
    run_real_episodes(again, 1)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(x) for x in lines)


def test_corrupt_record_in_the_middle_is_an_error_naming_the_line(tmp_path):
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 2)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    (tmp_path / "episodes.jsonl").write_text(lines[0] + "\n{garbage\n" + lines[1] + "\n")
    with pytest.raises(StateError, match="episodes.jsonl:2"):
        new_learner(tmp_path)


def test_sim_phase_persists_each_iteration_and_records_no_real_episode(tmp_path):
    learner = new_learner(tmp_path)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(1)
    records = learner.learn_in_sim(lambda om, ctx: problem.evaluate(om, ctx, rng), 2)
    assert len(records) == 2 and learner.iteration == 2
    resumed = new_learner(tmp_path)
    np.testing.assert_array_equal(resumed.policy.mean(), learner.policy.mean())
    with pytest.raises(ValueError, match="real episodes"):
        resumed.update()  # no real data yet: simulated rewards are never used
    run_real_episodes(resumed, 5)
    assert resumed.update()["n_episodes"] == 5


def record_sim_episodes(learner: Learner, n: int, seed: int = 0) -> None:
    """Episodes run in the simulator, recorded through the same path as real ones: each
    rewards the policy mean's opposite, so including them would move the update."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        learner.record_episode(cid, -omega, float(rng.uniform(2.0, 3.0)), [1.0, 1.0],
                               source="sim")


def test_real_update_uses_only_real_episodes_even_when_sim_ones_are_interleaved(tmp_path):
    mixed = new_learner(tmp_path / "mixed")
    only_real = new_learner(tmp_path / "real")
    for learner in (mixed, only_real):
        run_real_episodes(learner, 3, seed=5)
    record_sim_episodes(mixed, 4)
    run_real_episodes(mixed, 3, seed=6)
    run_real_episodes(only_real, 3, seed=6)
    # both sources are in the episode log, and come back from it on resume
    stored = LearnerStore(tmp_path / "mixed").read_jsonl(tmp_path / "mixed/episodes.jsonl")
    assert [e["source"] for e in stored] == ["real"] * 3 + ["sim"] * 4 + ["real"] * 3
    resumed = new_learner(tmp_path / "mixed")
    assert [e.source for e in resumed.episodes] == [e["source"] for e in stored]
    real_ids = [e.episode_id for e in resumed.episodes if e.source == "real"]
    assert [e.episode_id for e in resumed.pending_real_episodes()] == real_ids

    summary = resumed.update()
    assert summary["n_episodes"] == 6 and summary["episode_ids"] == real_ids
    # the same update as without any sim episode: the candidates differ (the sim
    # episodes drew from the RNG), so compare with the real episodes' own data
    reference = Learner(LearnerStore(tmp_path / "ref"), SETTINGS,
                        LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0)
    for e in resumed.episodes:
        if e.source == "real":
            reference.record_episode(e.candidate_id, np.array(e.omega), e.reward,
                                     e.constraints)
    assert reference.update()["new_mean"] == summary["new_mean"]
    # had the sim episodes been taken as real, the update would have differed
    as_real = Learner(LearnerStore(tmp_path / "as_real"), SETTINGS,
                      LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0)
    for e in resumed.episodes:
        as_real.record_episode(e.candidate_id, np.array(e.omega), e.reward, e.constraints)
    wrong = as_real.update()
    assert wrong["n_episodes"] == 10
    assert not np.allclose(wrong["new_mean"], summary["new_mean"], atol=1e-3)
    # sim episodes recorded after the update are not pending real data either
    record_sim_episodes(resumed, 2, seed=1)
    assert resumed.pending_real_episodes() == []
    with pytest.raises(ValueError, match="real episodes"):
        resumed.update()


def test_an_aborted_episode_survives_a_restart_and_stays_out_of_updates(tmp_path):
    """Was: the state loader refused every record with an ``aborted`` field (an unknown
    field), so the first aborted episode made the learner's state unreadable."""
    learner = new_learner(tmp_path)
    run_real_episodes(learner, 2)
    drawn = learner.propose()
    cid, omega = drawn.id, np.array(drawn.omega)
    learner.record_episode(cid, omega, 0.1, [1.0, 1.0], aborted="operator")
    run_real_episodes(learner, 1)
    again = new_learner(tmp_path)
    assert [e.aborted for e in again.episodes] == [None, None, "operator", None]
    pending = again.pending_real_episodes()
    assert len(pending) == 3 and all(e.aborted is None for e in pending)
    with pytest.raises(ValueError, match="already has an episode"):
        again.record_episode(cid, omega, 0.5, [1.0, 1.0])   # its candidate is used up
    assert again.update()["n_episodes"] == 3


def test_bad_episodes_are_rejected(tmp_path):
    learner = new_learner(tmp_path)
    drawn = learner.propose()
    cid, omega = drawn.id, np.array(drawn.omega)
    with pytest.raises(ValueError, match="finite"):
        learner.record_episode(cid, omega, float("nan"), [1.0, 1.0])
    with pytest.raises(ValueError, match="constraint"):
        learner.record_episode(cid, omega, 0.5, [1.0])
    assert learner.episodes == []


def test_a_stopped_sim_phase_keeps_its_finished_iterations_only(tmp_path):
    """A rollout that raises StopPhase (a cancelled goal) gives up the iteration under way:
    the finished one is committed, the second is not, and the phase ends."""
    from creps_ros.learning.learner_state import StopPhase

    learner = new_learner(tmp_path)
    problem = SafeRegionProblem()
    rng = np.random.default_rng(1)
    batches: list[int] = []

    def rollout(omegas, contexts):
        batches.append(len(omegas))
        if len(batches) == 2:
            raise StopPhase
        return problem.evaluate(omegas, contexts, rng)

    records = learner.learn_in_sim(rollout, 5, n_samples=7)
    assert batches == [7, 7] and len(records) == 1 and learner.iteration == 1
    assert new_learner(tmp_path).iteration == 1        # persisted as such
    stopped = learner.learn_in_sim(rollout, 5, should_stop=lambda: True)
    assert stopped == [] and learner.iteration == 1 and len(batches) == 2
    assert len(learner.learn_in_sim(rollout, 1)) == 1 and batches[-1] == SETTINGS.n_samples


def test_a_real_update_takes_its_noise_from_the_crossings_and_records_its_step(tmp_path):
    """All 10 episodes cross (the clear stop ended them) with rewards differing by
    thousandths: the update is held at eta's noise floor from their std, and its record
    says so, with the figures Table I and learner/progress carry."""
    import dataclasses

    real = dataclasses.replace(SETTINGS, relative_refit=True)
    learner = Learner(LearnerStore(tmp_path), SETTINGS,
                      LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)), 0,
                      real_settings=real, noise_from_crossings=True)
    rng = np.random.default_rng(4)
    rewards = 0.98 + 0.003 * rng.normal(size=10)
    for r in rewards:
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        learner.record_episode(cid, omega, float(r), [1.0, 1.0],
                               extra={"extrapolated": 5.0})
    summary = learner.update()
    assert summary["step_cut"] and summary["status"] == "noise_floor"
    assert summary["reward_noise"] == pytest.approx(np.std(rewards, ddof=1))
    assert summary["noise_source"] == "std of the batch's 10 crossing rewards"
    assert summary["eta"] == summary["eta_floor"] > 0 and summary["weight_kl"] < 0.5
    assert summary["mean_shift"] <= 2 * real.noise_shift and summary["refit"] == "relative"
    assert summary["why"].startswith("small step: the rewards differ within their noise")
    logged = LearnerStore(tmp_path).read_jsonl(tmp_path / "updates.jsonl")[-1]
    assert logged["why"] == summary["why"]
    # without crossings marked there is no estimate, and no floor
    for _ in range(10):
        drawn = learner.propose()
        cid, omega = drawn.id, np.array(drawn.omega)
        learner.record_episode(cid, omega, 0.98, [1.0, 1.0])
    second = learner.update()
    assert not second["step_cut"] and second["reward_noise"] == 0.0
    assert second["noise_source"].startswith("none: 0 crossing episode(s)")
