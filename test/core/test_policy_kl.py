"""The policy KL of an update: reported, and kept within epsilon on request."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.importance import ImportanceSamplingPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings


def one_update(policy, n: int = 10, seed: int = 0, **kw):
    settings = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=n, **kw)
    search = ConstrainedREPS(policy, settings, np.random.default_rng(seed))
    cands = search.ask()
    omegas = np.array([c.omega for c in cands])
    r, c = SafeRegionProblem().evaluate(omegas, None, np.random.default_rng(seed + 1))
    for k, rr, cc in zip(cands, r, c, strict=True):
        search.tell(k.id, rr, cc)
    return search.update(), search.policy


def test_policy_kl_is_reported_in_closed_form():
    old = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    record, new = one_update(old)
    assert record.policy_kl == pytest.approx(new.kl_divergence(old), rel=1e-12)
    assert record.as_dict()["policy_kl"] == record.policy_kl
    assert record.policy_step == 1.0
    # 10 samples of a 6-D Gaussian: the refit moves further than the weights' bound
    assert record.policy_kl > 0.5 >= record.result.kl - 1e-9


def test_limit_policy_kl_pulls_the_refit_back_into_the_trust_region():
    old = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    free, free_policy = one_update(old, seed=4)
    limited, policy = one_update(old, seed=4, limit_policy_kl=True)
    assert free.policy_kl > 0.5
    assert limited.policy_kl <= 0.5 and limited.policy_kl == pytest.approx(0.5, abs=1e-4)
    assert 0.0 < limited.policy_step < 1.0
    assert policy.kl_divergence(old) == pytest.approx(limited.policy_kl, rel=1e-12)
    # the step is taken along the line from the old policy to the free refit
    np.testing.assert_allclose(policy.mean(), limited.policy_step * free_policy.mean(),
                               atol=1e-12)


def test_interpolate_ends_and_checks():
    a = LinearGaussianPolicy(np.zeros(3), np.eye(3))
    b = LinearGaussianPolicy(np.ones(3), 2.0 * np.eye(3))
    assert a.interpolate(b, 0.0).kl_divergence(a) == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(a.interpolate(b, 1.0).cov, b.cov)
    with pytest.raises(ValueError, match="t must be"):
        a.interpolate(b, 1.5)


def test_policy_kl_without_a_closed_form_is_estimated_on_the_samples():
    gauss = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    old = ImportanceSamplingPolicy.from_gaussian(gauss.bias, gauss.cov)
    record, _ = one_update(old, n=100)
    assert np.isfinite(record.policy_kl) and record.policy_kl >= 0.0
    with pytest.raises(TypeError, match="interpolate"):
        one_update(old, n=100, seed=5, limit_policy_kl=True)
