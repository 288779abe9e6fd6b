"""The real update on 10-episode batches (creps_ros.bench.real_update's batches: the
policy after one real update, crossings 0.98 +- 0.003, stalls 0.055 +- 0.003), with the
shipped settings of config/creps.yaml against today's update."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from creps_ros.bench.real_update import (
    batch,
    main,
    real_update,
    settings_pair,
    start_policy,
    whitened,
)

OLD, NEW, ESTIMATE = settings_pair()


@pytest.fixture(scope="module")
def after_one_update():
    assert ESTIMATE
    return start_policy(OLD, 0, 10)


def _shift(policy, new) -> np.ndarray:
    return whitened(policy, new.mean()[None, :])[0]


def test_a_pure_noise_batch_leaves_the_mean_within_a_tenth_of_a_std(after_one_update):
    """To first order the relative refit moves the mean by sum (p_i - q_i) z_i with
    p_i - q_i = q_i n_i / eta independent of z: |shift|^2 ~ noise_shift^2 (N-1)/N chi2_6 / 6
    (the noise figure is the batch's own std, so its scale cancels). 0.1 = 2 noise_shift
    is exceeded with probability P(chi2_6 > 26.7) ~ 2e-4 per batch. Today's update moves
    the mean about 1 std on the same batches."""
    policy, u = after_one_update
    new_shifts, old_shifts = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        omegas, rewards, crossed = batch(policy, "pure noise", u, rng, 10)
        new, rec = real_update(policy, NEW, omegas, rewards, crossed, rng, True)
        old, _ = real_update(policy, OLD, omegas, rewards, crossed, rng, False)
        assert rec.step_cut and rec.result.kl < OLD.epsilon
        new_shifts.append(np.linalg.norm(_shift(policy, new)))
        old_shifts.append(np.linalg.norm(_shift(policy, old)))
    assert max(new_shifts) <= 2 * NEW.noise_shift
    assert min(old_shifts) > 2 * NEW.noise_shift  # fails on today's update


def test_an_informative_step_is_the_plain_one_without_the_refits_sampling_error(
        after_one_update):
    """Rewards far above the noise: the floor does not bind, the weights are today's, and
    the relative refit's mean step is the plain one minus the batch mean's own error
    (x_bar - mu), exactly: the same progress in expectation."""
    policy, u = after_one_update
    rng = np.random.default_rng(3)
    omegas, rewards, crossed = batch(policy, "informative", u, rng, 10)
    new, rec = real_update(policy, NEW, omegas, rewards, crossed, rng, True)
    old, rec_old = real_update(policy, OLD, omegas, rewards, crossed, rng, False)
    assert not rec.step_cut and rec.eta_floor < rec.result.eta
    np.testing.assert_allclose(rec.result.weights, rec_old.result.weights, atol=1e-12)
    np.testing.assert_allclose(new.mean(), old.mean() - (omegas.mean(0) - policy.mean()),
                               atol=1e-12)


def test_shuffling_the_rewards_of_an_informative_batch_changes_the_step(after_one_update):
    """Progress along the direction the rewards depend on: ~0.66 std per informative batch
    (bench.real_update), 0 in expectation shuffled, with a per-batch spread of
    |step| / sqrt(6) ~ 0.27; over 20 batches each mean is within ~0.06 (1 sd) of its
    expectation, so a difference above 0.3 is five of those below the expected 0.66."""
    policy, u = after_one_update
    progress = {False: [], True: []}
    for seed in range(20):
        for shuffled in (False, True):
            rng = np.random.default_rng(seed)
            omegas, rewards, crossed = batch(policy, "informative", u, rng, 10, shuffled)
            new, _ = real_update(policy, NEW, omegas, rewards, crossed, rng, True)
            progress[shuffled].append(_shift(policy, new) @ u)
    assert np.mean(progress[False]) - np.mean(progress[True]) > 0.3


def test_the_shipped_default_keeps_todays_update_in_the_simulation_phase():
    """``small_batch_update: real``: the simulation phase keeps today's settings (plain
    refit, no noise floor: ``solve`` without a floor and ``fit``, the code as it was), the
    real phase takes the small-batch update with the noise from the crossing rewards."""
    from creps_ros.common.resources import config_path
    from creps_ros.learning.creps_config import load_learning_config

    cfg = load_learning_config(config_path("creps.yaml"))
    assert not cfg.settings.relative_refit and cfg.settings.reward_noise == 0
    assert cfg.real_settings == dataclasses.replace(cfg.settings, relative_refit=True)
    assert cfg.noise_from_crossings


def test_the_bench_prints_old_and_new_and_the_targets(capsys):
    main(["--repeats", "3"])
    out = capsys.readouterr().out
    for label in ("pure noise", "demo-like shuffled", "informative shuffled", "targets:"):
        assert label in out
