"""The update of small noisy batches in the core: eta's noise floor (``solve(eta_floor=)``)
and the refit relative to the current policy (LinearGaussianPolicy.fit_relative,
CrepsSettings ``relative_refit`` / ``reward_noise`` / ``noise_shift``). The real-phase
batches themselves: test/bench/test_real_update_bench.py."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from creps_ros.core.creps import solve
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, eta_floor, run

PLAIN = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=100)


def test_uniform_weights_leave_the_policy_unchanged():
    rng = np.random.default_rng(0)
    policy = LinearGaussianPolicy(rng.normal(size=6), 0.3 * np.eye(6) + 0.05)
    omegas = policy.sample(rng, n=10)
    same = policy.fit_relative(omegas, np.full(10, 0.1))
    np.testing.assert_array_equal(same.mean(), policy.mean())
    np.testing.assert_allclose(same.cov, policy.cov, rtol=1e-12, atol=1e-14)
    assert policy.fit(omegas, np.full(10, 0.1)).kl_divergence(policy) > 0.1  # the plain refit


def test_relative_refit_keeps_a_contextual_policy_with_uniform_weights():
    rng = np.random.default_rng(1)
    policy = LinearGaussianPolicy(np.zeros(3), np.eye(3), gain=rng.normal(size=(3, 2)))
    ctx = rng.normal(size=(12, 2))
    omegas = policy.sample(rng, contexts=ctx)
    same = policy.fit_relative(omegas, np.full(12, 1 / 12), contexts=ctx)
    np.testing.assert_allclose(same.gain, policy.gain, atol=1e-12)
    np.testing.assert_allclose(same.mean(ctx), policy.mean(ctx), atol=1e-12)


def test_eta_floor_binds_only_below_it_and_keeps_the_bounds():
    rng = np.random.default_rng(2)
    rewards = 0.98 + 0.003 * rng.normal(size=10)
    safe = np.ones(10)
    safe[:3] = 0.0  # E_q[safe] = 0.7 < 0.8: the floored answer must still meet the bound
    plain = solve(rewards, safe, epsilon=0.5, min_expected=0.8)
    floored = solve(rewards, safe, epsilon=0.5, min_expected=0.8, eta_floor=0.05)
    assert plain.kl == pytest.approx(0.5, rel=1e-6) and plain.eta < 0.05
    assert floored.status == "noise_floor" and floored.eta == 0.05
    assert floored.expected_constraints[0] >= 0.8 - 1e-7 and floored.kl < plain.kl
    spread = solve(np.linspace(0, 1, 10), np.ones(10), epsilon=0.5, min_expected=0.8,
                   eta_floor=0.05)
    assert spread.status == "optimal" and spread.eta > 0.05


def test_eta_floor_formula():
    q = np.full(10, 0.1)
    assert eta_floor(0.0, 6, q, 0.05) == 0.0
    assert eta_floor(0.003, 6, q, 0.05) == pytest.approx(0.003 * np.sqrt(0.6) / 0.05)


def _curve(settings: CrepsSettings, seed: int) -> list[float]:
    problem = SafeRegionProblem()
    search = ConstrainedREPS(LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6)),
                             settings,
                             np.random.default_rng(seed))
    rng = np.random.default_rng(100 + seed)
    return [r.mean_reward for r in run(search, lambda om, c: problem.evaluate(om, c, rng), 10)]


def test_the_small_batch_update_in_a_simulation_phase_learns_as_well():
    """The builtin problem (its stated reward noise 0.01 as the noise figure): the curve
    with the small-batch update ends level with today's or above: 4 seeds of 100-sample
    batches, whose mean rewards spread ~0.2 / sqrt(100) = 0.02 each (0.01 over 4 seeds),
    so 0.05 is five of those. (The shipped default keeps today's update in the simulation
    phase: test/bench/test_real_update_bench.py.)"""
    small = dataclasses.replace(PLAIN, relative_refit=True,
                                reward_noise=SafeRegionProblem().noise)
    plain = [_curve(PLAIN, s) for s in range(4)]
    new = [_curve(small, s) for s in range(4)]
    assert np.mean([c[-1] for c in new]) >= np.mean([c[-1] for c in plain]) - 0.05
    assert np.mean([c[-1] for c in new]) > np.mean([c[0] for c in new]) + 0.2
