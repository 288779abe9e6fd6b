"""The paper's toy example (Fig. 2) and its numbers, reproduced."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.core.creps import solve
from creps_ros.core.problems import paper_toy, paper_toy_update

SEEDS = range(40)


@pytest.mark.parametrize("seed", SEEDS)
def test_epsilon_015_meets_safety_when_feasible(seed):
    _, reward, safe = paper_toy(1000, np.random.default_rng(seed))
    res = solve(reward, safe, epsilon=0.15, min_expected=0.6)
    assert res.kl <= 0.15 + 1e-6
    if res.feasible:
        assert res.expected_constraints[0] >= 0.6 - 1e-6
        assert res.status == "optimal"
    else:
        # infeasible seeds are reported with the best reachable safety, just short of 0.6
        assert 0.55 < res.expected_constraints[0] < 0.6


def test_epsilon_015_is_feasible_for_most_seeds():
    feasible = [solve(*paper_toy(1000, np.random.default_rng(s))[1:], epsilon=0.15,
                      min_expected=0.6).feasible for s in SEEDS]
    assert np.mean(feasible) >= 0.85


@pytest.mark.parametrize("seed", SEEDS)
def test_epsilon_01_reports_infeasibility_without_diverging(seed):
    _, reward, safe = paper_toy(1000, np.random.default_rng(seed))
    res = solve(reward, safe, epsilon=0.1, min_expected=0.6)
    assert res.kl <= 0.1 + 1e-6
    assert np.isfinite(res.eta) and 0 < res.eta < 1e3
    assert np.all(np.isfinite(res.gamma)) and np.all(res.gamma < 1e3)
    if not res.feasible:
        assert res.status == "infeasible"
        # the returned distribution is the safest within the KL ball (0.576 +- 0.016
        # over 100 seeds: docs/benchmarks.md, "Paper toy example (Fig. 2)")
        assert 0.5 < res.expected_constraints[0] < 0.6
        assert res.best_margin is not None and res.best_margin < 0


def test_epsilon_01_is_infeasible_for_most_seeds():
    infeasible = [not solve(*paper_toy(1000, np.random.default_rng(s))[1:], epsilon=0.1,
                            min_expected=0.6).feasible for s in SEEDS]
    assert np.mean(infeasible) >= 0.8


def test_fresh_samples_from_refit_gaussian_are_less_safe_than_the_weights():
    """The dual promises 0.6 on the reweighted samples; the refit Gaussian cannot follow
    the sharp edge at 0.5, so its fresh samples are about 0.1 less safe (docs/benchmarks.md)."""
    rows = [paper_toy_update(s, 0.15) for s in range(10)]
    reweighted = np.mean([r["reweighted"] for r in rows])
    fresh = np.mean([r["fresh"] for r in rows])
    assert reweighted >= 0.59
    assert 0.4 < fresh < reweighted - 0.05
    # and the refit moved the mean towards the safe side, away from the prior's 0.3
    assert np.mean([r["mean"] for r in rows]) > 0.4
