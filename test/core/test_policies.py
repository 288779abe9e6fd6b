"""Upper-level policies: Gaussian and importance-sampling representations, fit, persistence."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.importance import ImportanceSamplingPolicy, silverman_factor
from creps_ros.core.policies import load_policy, policy_from_dict
from creps_ros.core.policy_io import FORMAT, VERSION, PolicyFormatError
from creps_ros.core.upper_policy import UpperLevelPolicy

MEAN3 = np.array([1.0, -2.0, 0.5])
COV3 = np.array([[2.0, 0.6, -0.3], [0.6, 1.0, 0.2], [-0.3, 0.2, 0.5]])
GAIN3x2 = np.array([[1.0, 2.0], [0.0, -1.0], [3.0, 0.5]])


def _is_pd(mat: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(mat)
    except np.linalg.LinAlgError:
        return False
    return bool(np.allclose(mat, mat.T, rtol=0, atol=1e-12 * max(1.0, np.abs(mat).max())))


def _contextual_gaussian() -> LinearGaussianPolicy:
    return LinearGaussianPolicy(MEAN3, COV3, GAIN3x2)


def _contextual_is() -> ImportanceSamplingPolicy:
    rng = np.random.default_rng(3)
    ctx = rng.normal(size=(40, 2))
    parts = ctx @ GAIN3x2.T + rng.normal(size=(40, 3))
    return ImportanceSamplingPolicy(
        parts, rng.random(40) + 0.1, 0.2 * COV3, ctx, 0.3 * np.eye(2), max_particles=100
    )


# ---------------------------------------------------------------- protocol / basics


def test_both_classes_satisfy_protocol() -> None:
    assert isinstance(_contextual_gaussian(), UpperLevelPolicy)
    assert isinstance(ImportanceSamplingPolicy.from_gaussian(MEAN3, COV3), UpperLevelPolicy)


@pytest.mark.parametrize("make", [_contextual_gaussian, _contextual_is])
def test_sampling_is_deterministic_by_seed(make) -> None:
    pol = make()
    ctx = np.random.default_rng(9).normal(size=(50, 2))
    a = pol.sample(np.random.default_rng(123), contexts=ctx)
    b = pol.sample(np.random.default_rng(123), contexts=ctx)
    c = pol.sample(np.random.default_rng(124), contexts=ctx)
    assert a.shape == (50, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("make", [_contextual_gaussian, _contextual_is])
def test_sample_rejects_global_random_state_and_bad_context_shapes(make) -> None:
    pol = make()
    with pytest.raises(TypeError, match="rng"):
        pol.sample(np.random, contexts=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="contexts"):
        pol.sample(np.random.default_rng(0), 5)  # contextual policy needs contexts
    with pytest.raises(ValueError, match="contexts"):
        pol.sample(np.random.default_rng(0), 5, contexts=np.zeros((4, 2)))  # n mismatch
    with pytest.raises(ValueError, match="contexts"):
        pol.sample(np.random.default_rng(0), contexts=np.zeros((4, 3)))  # wrong d


def test_gaussian_constructor_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="cov: .*positive definite"):
        LinearGaussianPolicy(np.zeros(2), np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="cov: .*symmetric"):
        LinearGaussianPolicy(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="cov: expected shape"):
        LinearGaussianPolicy(np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="mean: .*non-finite"):
        LinearGaussianPolicy(np.array([0.0, np.nan]), np.eye(2))
    with pytest.raises(ValueError, match="gain: expected shape"):
        LinearGaussianPolicy(np.zeros(2), np.eye(2), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="shrinkage"):
        LinearGaussianPolicy(np.zeros(2), np.eye(2), shrinkage=-1.0)
    with pytest.raises(ValueError, match="cov_floor"):
        LinearGaussianPolicy(np.zeros(2), np.eye(2), cov_floor=0.0)


def test_is_constructor_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="weights: .*negative"):
        ImportanceSamplingPolicy(np.zeros((2, 1)), [1.0, -0.5], np.eye(1))
    with pytest.raises(ValueError, match="weights: .*positive sum"):
        ImportanceSamplingPolicy(np.zeros((2, 1)), [0.0, 0.0], np.eye(1))
    with pytest.raises(ValueError, match="bandwidth: .*positive definite"):
        ImportanceSamplingPolicy(np.zeros((2, 1)), [1.0, 1.0], -np.eye(1))
    with pytest.raises(ValueError, match="context_bandwidth: required"):
        ImportanceSamplingPolicy(np.zeros((2, 1)), [1.0, 1.0], np.eye(1), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="max_particles"):
        ImportanceSamplingPolicy(np.zeros((3, 1)), np.ones(3), np.eye(1), max_particles=2)


def test_policies_are_immutable_values() -> None:
    pol = LinearGaussianPolicy(MEAN3, COV3)
    with pytest.raises(ValueError):
        pol.cov[0, 0] = 5.0
    x = pol.sample(np.random.default_rng(0), 100)
    cov_before = np.array(pol.cov)
    new = pol.fit(x + 10.0, np.ones(100))
    np.testing.assert_array_equal(pol.cov, cov_before)
    np.testing.assert_array_equal(pol.bias, MEAN3)
    assert new is not pol and not np.allclose(new.bias, pol.bias)


# ---------------------------------------------------------------- Gaussian: moments / density


def test_gaussian_sample_moments_match() -> None:
    pol = LinearGaussianPolicy(MEAN3, COV3)
    x = pol.sample(np.random.default_rng(1), 200_000)
    np.testing.assert_allclose(x.mean(axis=0), MEAN3, atol=0.02)
    np.testing.assert_allclose(np.cov(x.T), COV3, atol=0.02)


def test_gaussian_contextual_sample_moments_match() -> None:
    pol = _contextual_gaussian()
    phi = np.array([0.7, -1.3])
    x = pol.sample(np.random.default_rng(2), contexts=np.tile(phi, (100_000, 1)))
    np.testing.assert_allclose(x.mean(axis=0), MEAN3 + GAIN3x2 @ phi, atol=0.02)
    np.testing.assert_allclose(np.cov(x.T), COV3, atol=0.03)
    np.testing.assert_allclose(pol.mean(phi), MEAN3 + GAIN3x2 @ phi)


def test_gaussian_log_density_matches_scipy() -> None:
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(20, 3)) * 3.0
    pol = LinearGaussianPolicy(MEAN3, COV3)
    np.testing.assert_allclose(
        pol.log_density(pts), multivariate_normal(MEAN3, COV3).logpdf(pts), rtol=1e-10
    )
    cpol = _contextual_gaussian()
    ctx = rng.normal(size=(20, 2))
    expected = [
        multivariate_normal(MEAN3 + GAIN3x2 @ c, COV3).logpdf(x)
        for x, c in zip(pts, ctx, strict=True)
    ]
    np.testing.assert_allclose(cpol.log_density(pts, ctx), expected, rtol=1e-10)


def test_gaussian_entropy_and_kl() -> None:
    pol = LinearGaussianPolicy(MEAN3, COV3)
    assert pol.entropy() == pytest.approx(multivariate_normal(MEAN3, COV3).entropy(), rel=1e-12)
    assert pol.kl_divergence(pol) == pytest.approx(0.0, abs=1e-12)
    # 1-D closed form: KL(N(m1,s1^2)||N(m2,s2^2)).
    p1 = LinearGaussianPolicy([0.5], [[0.25]])
    p2 = LinearGaussianPolicy([-1.0], [[4.0]])
    closed = np.log(2.0 / 0.5) + (0.25 + 1.5**2) / (2 * 4.0) - 0.5
    assert p1.kl_divergence(p2) == pytest.approx(closed, rel=1e-12)
    # Contextual: same cov, gains differ -> mean over contexts of half the Mahalanobis term.
    c1 = LinearGaussianPolicy([0.0], [[1.0]], [[1.0]])
    c2 = LinearGaussianPolicy([0.0], [[1.0]], [[0.0]])
    ctx = np.array([[1.0], [3.0]])
    assert c1.kl_divergence(c2, ctx) == pytest.approx(0.5 * (1.0 + 9.0) / 2.0, rel=1e-12)


# ---------------------------------------------------------------- Gaussian: fit


def test_gaussian_fit_uniform_weights_recovers_gaussian() -> None:
    truth = LinearGaussianPolicy(MEAN3, COV3)
    x = truth.sample(np.random.default_rng(5), 50_000)
    start = LinearGaussianPolicy(np.zeros(3), 10.0 * np.eye(3))
    fitted = start.fit(x, np.full(50_000, 1.0 / 50_000))
    np.testing.assert_allclose(fitted.bias, MEAN3, atol=0.03)
    np.testing.assert_allclose(fitted.cov, COV3, atol=0.04)


def test_gaussian_fit_without_shrinkage_is_weighted_unbiased_cov_around_new_mean() -> None:
    rng = np.random.default_rng(6)
    x = rng.normal(size=(300, 3)) @ np.linalg.cholesky(COV3).T + 7.0
    w = rng.random(300) ** 3
    w /= w.sum()
    pol = LinearGaussianPolicy(np.zeros(3), np.eye(3), shrinkage=0.0, cov_rel_floor=0.0)
    fitted = pol.fit(x, w)
    np.testing.assert_allclose(fitted.bias, w @ x, rtol=1e-12)
    # numpy's aweights correction is exactly 1 / (1 - sum w^2) for normalised w.
    np.testing.assert_allclose(fitted.cov, np.cov(x.T, aweights=w), rtol=1e-9)


def test_gaussian_fit_cov_is_around_new_mean_not_old_mean() -> None:
    # Old mean 0, samples tightly around 10: around the old mean the "covariance" would be
    # ~100 * ones; around the new mean it is ~0.01 * I.
    rng = np.random.default_rng(7)
    x = 10.0 + 0.1 * rng.normal(size=(2000, 2))
    old = LinearGaussianPolicy(np.zeros(2), np.eye(2), shrinkage=0.0, cov_rel_floor=0.0)
    fitted = old.fit(x, np.ones(2000))
    around_old = (x - old.bias).T @ (x - old.bias) / 2000
    around_new = np.cov(x.T)
    assert np.abs(fitted.cov - around_new).max() < 1e-6
    assert np.abs(fitted.cov - around_old).max() > 50.0
    # Same with default shrinkage: the prior pulls towards I, but nowhere near 100.
    default = LinearGaussianPolicy(np.zeros(2), np.eye(2)).fit(x, np.ones(2000))
    assert np.all(np.diag(default.cov) < 0.05)


def test_gaussian_shrinkage_formula_and_strength_grows_as_ess_shrinks() -> None:
    rng = np.random.default_rng(8)
    x = 0.1 * rng.normal(size=(100, 2))
    old_cov = np.eye(2)
    pol = LinearGaussianPolicy(np.zeros(2), old_cov, shrinkage=3.0, cov_rel_floor=0.0)
    w = np.exp(-rng.random(100) * 4.0)
    w /= w.sum()
    ess = 1.0 / np.sum(w**2)
    expected = ((ess - 1.0) * np.cov(x.T, aweights=w) + 3.0 * old_cov) / (ess - 1.0 + 3.0)
    np.testing.assert_allclose(pol.fit(x, w).cov, expected, rtol=1e-9)
    # More concentrated weights (lower ESS) -> closer to the old covariance.
    traces = []
    for beta in (0.0, 5.0, 20.0, 80.0):
        wb = np.exp(-beta * np.linspace(0.0, 1.0, 100))
        traces.append(np.trace(pol.fit(x, wb).cov))
    assert all(a < b for a, b in zip(traces, traces[1:], strict=False))
    assert traces[-1] < np.trace(old_cov)


@pytest.mark.parametrize("n_support", [1, 2])
@pytest.mark.parametrize("d", [0, 2])
def test_gaussian_fit_pd_with_weight_on_one_or_two_samples(n_support: int, d: int) -> None:
    rng = np.random.default_rng(10)
    gain = np.zeros((3, d)) if d else None
    pol = LinearGaussianPolicy(MEAN3, COV3, gain)
    ctx = rng.normal(size=(50, d)) if d else None
    x = pol.sample(rng, 50, contexts=ctx)
    w = np.zeros(50)
    w[[4, 17][:n_support]] = 1.0
    fitted = pol.fit(x, w, ctx)
    assert _is_pd(fitted.cov)
    assert np.min(np.linalg.eigvalsh(fitted.cov)) >= fitted.cov_floor
    # All weight on one sample: no spread information, the old covariance is kept.
    if n_support == 1:
        np.testing.assert_allclose(fitted.cov, COV3, rtol=1e-9)
        np.testing.assert_allclose(fitted.mean(ctx[4] if d else None), x[4], atol=1e-9)
    assert np.all(np.isfinite(fitted.log_density(x, ctx)))


def test_gaussian_fit_pd_with_duplicated_samples() -> None:
    pol = LinearGaussianPolicy(MEAN3, COV3)
    x = np.tile([0.3, 0.2, 0.1], (80, 1))
    fitted = pol.fit(x, np.ones(80))
    assert _is_pd(fitted.cov)
    np.testing.assert_allclose(fitted.bias, [0.3, 0.2, 0.1])
    # Without shrinkage the relative floor alone keeps it PD: >= cov_rel_floor * old.
    bare = LinearGaussianPolicy(MEAN3, COV3, shrinkage=0.0).fit(x, np.ones(80))
    assert _is_pd(bare.cov)
    white = np.linalg.solve(np.linalg.cholesky(COV3), bare.cov)
    white = np.linalg.solve(np.linalg.cholesky(COV3), white.T)
    np.testing.assert_allclose(np.linalg.eigvalsh(white), bare.cov_rel_floor, rtol=1e-6)
    # Duplicated rows that carry the weight (two copies of the same point).
    y = pol.sample(np.random.default_rng(0), 30)
    y[5] = y[6]
    w = np.zeros(30)
    w[[5, 6]] = 0.5
    assert _is_pd(pol.fit(y, w).cov)


def test_gaussian_contextual_fit_recovers_gain_and_generalises() -> None:
    rng = np.random.default_rng(11)
    a = np.array([1.0, 2.0, 3.0])
    noise_cov = np.diag([0.04, 0.01, 0.09])
    phi = rng.uniform(-2.0, 2.0, size=(3000, 2))
    om = a + phi @ GAIN3x2.T + rng.multivariate_normal(np.zeros(3), noise_cov, 3000)
    start = LinearGaussianPolicy(np.zeros(3), np.eye(3), np.zeros((3, 2)))
    fitted = start.fit(om, np.ones(3000), phi)
    np.testing.assert_allclose(fitted.gain, GAIN3x2, atol=0.02)
    np.testing.assert_allclose(fitted.bias, a, atol=0.02)
    np.testing.assert_allclose(fitted.cov, noise_cov, atol=0.01)
    # Held-out contexts (partly outside the training range).
    phi_test = rng.uniform(-3.0, 3.0, size=(500, 2))
    om_test = a + phi_test @ GAIN3x2.T + rng.multivariate_normal(np.zeros(3), noise_cov, 500)
    np.testing.assert_allclose(fitted.mean(phi_test), a + phi_test @ GAIN3x2.T, atol=0.1)
    truth = LinearGaussianPolicy(a, noise_cov, GAIN3x2)
    gap = np.mean(truth.log_density(om_test, phi_test) - fitted.log_density(om_test, phi_test))
    assert abs(gap) < 0.05


def test_gaussian_contextual_unweighted_ols_cov_uses_regression_dof() -> None:
    rng = np.random.default_rng(12)
    phi = rng.normal(size=(25, 2))
    om = phi @ GAIN3x2.T + rng.normal(size=(25, 3))
    pol = LinearGaussianPolicy(
        np.zeros(3), np.eye(3), np.zeros((3, 2)), shrinkage=0.0, ridge=0.0, cov_rel_floor=0.0
    )
    fitted = pol.fit(om, np.ones(25), phi)
    design = np.hstack([np.ones((25, 1)), phi])
    coef, *_ = np.linalg.lstsq(design, om, rcond=None)
    resid = om - design @ coef
    np.testing.assert_allclose(fitted.gain, coef[1:].T, atol=1e-10)
    np.testing.assert_allclose(fitted.bias, coef[0], atol=1e-10)
    np.testing.assert_allclose(fitted.cov, resid.T @ resid / (25 - 3), rtol=1e-8)


def test_gaussian_ridge_keeps_old_gain_when_weights_do_not_identify_it() -> None:
    # Weight on a single context: the gain is not identifiable and must not blow up.
    rng = np.random.default_rng(13)
    pol = _contextual_gaussian()
    phi = rng.normal(size=(40, 2))
    om = pol.sample(rng, contexts=phi)
    w = np.full(40, 1e-14)
    w[0] = 1.0
    fitted = pol.fit(om, w, phi)
    np.testing.assert_allclose(fitted.gain, GAIN3x2, atol=1e-3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    p=st.integers(1, 4),
    d=st.integers(0, 2),
    n=st.integers(1, 25),
    seed=st.integers(0, 2**32 - 1),
    beta=st.sampled_from([0.0, 1.0, 30.0, 1e3, 1e6]),
    zero_frac=st.floats(0.0, 0.95),
    duplicate=st.booleans(),
    scale=st.sampled_from([1e-6, 1.0, 1e3]),
)
def test_fit_always_returns_valid_policy(
    p: int, d: int, n: int, seed: int, beta: float, zero_frac: float, duplicate: bool, scale: float
) -> None:
    rng = np.random.default_rng(seed)
    om = scale * rng.normal(size=(n, p))
    if duplicate:
        om[: n // 2] = om[0]
    ctx = rng.normal(size=(n, d)) if d else None
    w = np.exp(-beta * rng.random(n))
    w[rng.random(n) < zero_frac] = 0.0
    if w.sum() == 0.0:
        w[rng.integers(n)] = 1.0
    gpol = LinearGaussianPolicy(np.zeros(p), np.eye(p), np.zeros((p, d)) if d else None).fit(
        om, w, ctx
    )
    assert _is_pd(gpol.cov)
    assert np.all(np.isfinite(gpol.bias)) and np.all(np.isfinite(gpol.gain))
    assert np.all(np.isfinite(gpol.log_density(om, ctx)))
    ipol = (
        _contextual_is_like(p, d)
        if d
        else ImportanceSamplingPolicy.from_gaussian(np.zeros(p), np.eye(p))
    ).fit(om, w, ctx)
    assert _is_pd(ipol.bandwidth)
    if d:
        assert _is_pd(ipol.context_bandwidth)
    assert np.isclose(ipol.weights.sum(), 1.0) and np.all(ipol.weights > 0)
    assert np.all(np.isfinite(ipol.log_density(om, ctx)))
    assert np.all(np.isfinite(ipol.sample(rng, n, contexts=ctx)))


def _contextual_is_like(p: int, d: int) -> ImportanceSamplingPolicy:
    return ImportanceSamplingPolicy.from_gaussian(np.zeros(p), np.eye(p), np.eye(d))


# ---------------------------------------------------------------- importance sampling


def test_is_single_particle_equals_gaussian() -> None:
    pol = ImportanceSamplingPolicy.from_gaussian(MEAN3, COV3)
    pts = np.random.default_rng(14).normal(size=(10, 3))
    np.testing.assert_allclose(
        pol.log_density(pts), multivariate_normal(MEAN3, COV3).logpdf(pts), rtol=1e-10
    )
    np.testing.assert_allclose(pol.mean(), MEAN3)


def test_is_log_density_matches_explicit_mixture_and_is_stable_far_away() -> None:
    rng = np.random.default_rng(15)
    parts = rng.normal(size=(7, 2)) * 3.0
    w = rng.random(7)
    w /= w.sum()
    h = np.array([[0.5, 0.1], [0.1, 0.3]])
    pol = ImportanceSamplingPolicy(parts, w, h)
    pts = rng.normal(size=(12, 2)) * 4.0
    comps = np.stack([multivariate_normal(c, h).logpdf(pts) for c in parts], axis=1)
    np.testing.assert_allclose(pol.log_density(pts), logsumexp(comps + np.log(w), axis=1))
    far = pol.log_density(np.array([[1e3, -1e3]]))
    assert np.isfinite(far[0]) and far[0] < -1e5


def test_is_sample_moments_match_mixture() -> None:
    rng = np.random.default_rng(16)
    parts = rng.normal(size=(5, 2)) * 2.0
    w = np.array([0.4, 0.3, 0.15, 0.1, 0.05])
    h = np.array([[0.2, 0.05], [0.05, 0.1]])
    pol = ImportanceSamplingPolicy(parts, w, h)
    x = pol.sample(np.random.default_rng(17), 200_000)
    mu = w @ parts
    cov = h + (parts - mu).T @ ((parts - mu) * w[:, None])
    np.testing.assert_allclose(x.mean(axis=0), mu, atol=0.02)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.03)
    np.testing.assert_allclose(pol.mean(), mu)


def test_is_zero_weight_particles_are_never_sampled() -> None:
    pol = ImportanceSamplingPolicy(
        np.array([[0.0], [100.0], [200.0]]), [0.5, 0.0, 0.5], 1e-4 * np.eye(1)
    )
    x = pol.sample(np.random.default_rng(18), 5000)
    assert not np.any(np.abs(x - 100.0) < 10.0)
    assert 0.45 < np.mean(x < 50.0) < 0.55


def test_is_fit_represents_multimodal_distribution() -> None:
    rng = np.random.default_rng(19)
    a, b = np.array([-4.0, 0.0]), np.array([4.0, 0.0])
    start = ImportanceSamplingPolicy.from_gaussian(np.zeros(2), 16.0 * np.eye(2))
    x = start.sample(rng, 3000)
    dist2 = np.minimum(((x - a) ** 2).sum(1), ((x - b) ** 2).sum(1))
    w = np.exp(-dist2 / (2 * 0.5**2))
    fitted = start.fit(x, w)
    s = fitted.sample(np.random.default_rng(20), 4000)
    near_a = np.mean(np.linalg.norm(s - a, axis=1) < 2.5)
    near_b = np.mean(np.linalg.norm(s - b, axis=1) < 2.5)
    assert near_a > 0.3 and near_b > 0.3
    assert np.mean(np.linalg.norm(s, axis=1) < 1.0) < 0.05
    lp = fitted.log_density(np.stack([a, np.zeros(2), b]))
    assert lp[0] > lp[1] + 1.0 and lp[2] > lp[1] + 1.0
    # The Gaussian refit of the same weights cannot: its mode is between the clusters.
    g = LinearGaussianPolicy(np.zeros(2), 16.0 * np.eye(2)).fit(x, w)
    glp = g.log_density(np.stack([a, np.zeros(2), b]))
    assert glp[1] > glp[0] and glp[1] > glp[2]


def test_is_fit_prunes_caps_and_renormalises() -> None:
    rng = np.random.default_rng(21)
    x = rng.normal(size=(50, 2))
    w = np.zeros(50)
    w[:30] = np.arange(1, 31, dtype=float)  # 20 zeros dropped, 30 candidates
    pol = ImportanceSamplingPolicy.from_gaussian(np.zeros(2), np.eye(2), max_particles=10)
    fitted = pol.fit(x, w)
    assert fitted.n_particles == 10
    np.testing.assert_array_equal(fitted.particles, x[20:30])  # the 10 heaviest, in order
    np.testing.assert_allclose(fitted.weights, w[20:30] / w[20:30].sum())
    assert fitted.max_particles == 10


def test_is_bandwidth_rule_and_floor() -> None:
    rng = np.random.default_rng(22)
    x = rng.normal(size=(400, 2)) * [2.0, 0.5]
    pol = ImportanceSamplingPolicy.from_gaussian(np.zeros(2), np.eye(2))
    fitted = pol.fit(x, np.ones(400))
    expected = silverman_factor(400.0, 2) ** 2 * np.cov(x.T)
    np.testing.assert_allclose(fitted.bandwidth, expected, rtol=1e-9)
    sharp = ImportanceSamplingPolicy.from_gaussian(
        np.zeros(2), 0.1 * np.eye(2), bandwidth_scale=0.5
    ).fit(x, np.ones(400))
    np.testing.assert_allclose(sharp.bandwidth, 0.25 * expected, rtol=1e-9)
    # Weighted: the ESS (not the sample count) enters Silverman's rule.
    wv = np.exp(-3.0 * np.arange(400) / 400.0)
    wv /= wv.sum()
    ess = 1.0 / np.sum(wv**2)
    assert ess < 300.0
    weighted = pol.fit(x, wv)
    expected_w = silverman_factor(ess, 2) ** 2 * np.cov(x.T, aweights=wv)
    np.testing.assert_allclose(weighted.bandwidth, expected_w, rtol=1e-9)
    # ESS = 1: the weighted covariance is 0; the bandwidth is floored at rel_floor * old.
    w = np.zeros(400)
    w[7] = 1.0
    single = pol.fit(x, w)
    assert single.n_particles == 1
    np.testing.assert_allclose(single.bandwidth, pol.bandwidth_rel_floor * np.eye(2))
    # Repeated degenerate updates shrink geometrically but never below the absolute floor.
    cur = single
    for _ in range(20):
        cur = cur.fit(cur.particles, [1.0])
    assert _is_pd(cur.bandwidth)
    assert np.min(np.linalg.eigvalsh(cur.bandwidth)) >= 0.99 * cur.bandwidth_floor


def test_is_contextual_conditioning() -> None:
    rng = np.random.default_rng(23)
    ctx = np.concatenate([rng.normal(-1.0, 0.1, 200), rng.normal(1.0, 0.1, 200)])[:, None]
    om = np.where(ctx < 0, -3.0, 3.0) + 0.1 * rng.normal(size=(400, 1))
    start = ImportanceSamplingPolicy.from_gaussian([0.0], [[9.0]], [[1.0]])
    fitted = start.fit(om, np.ones(400), ctx)
    assert fitted.n_features == 1
    s_neg = fitted.sample(np.random.default_rng(24), contexts=np.full((2000, 1), -1.0))
    s_pos = fitted.sample(np.random.default_rng(24), contexts=np.full((2000, 1), 1.0))
    assert np.mean(s_neg < 0) > 0.95 and np.mean(s_pos > 0) > 0.95
    np.testing.assert_allclose(fitted.mean(np.array([[-1.0], [1.0]]))[:, 0], [-3, 3], atol=0.1)
    # A context far from all particles still gives a proper, finite conditional.
    far = fitted.log_density(np.array([[3.0]]), np.array([[1e4]]))
    assert np.isfinite(far[0])
    assert fitted.mean(np.array([1e4]))[0] == pytest.approx(3.0, abs=0.1)
    # Conditional log density integrates to one over omega (1-D check on a grid).
    grid = np.linspace(-10, 10, 4001)[:, None]
    dens = np.exp(fitted.log_density(grid, np.full_like(grid, 0.3)))
    assert np.sum(dens) * (grid[1, 0] - grid[0, 0]) == pytest.approx(1.0, abs=1e-3)


# ---------------------------------------------------------------- persistence


def _policies() -> list:
    rng = np.random.default_rng(25)
    g = LinearGaussianPolicy(MEAN3, COV3)
    x = g.sample(rng, 60)
    ig = ImportanceSamplingPolicy.from_gaussian(MEAN3, COV3).fit(x, rng.random(60))
    return [g, _contextual_gaussian(), ig, _contextual_is()]


@pytest.mark.parametrize("idx", range(4))
def test_save_load_round_trip_reproduces_samples(tmp_path: Path, idx: int) -> None:
    pol = _policies()[idx]
    path = tmp_path / "policy.json"
    pol.save(path)
    loaded = type(pol).load(path)
    any_kind = load_policy(path)
    assert type(any_kind) is type(pol)
    ctx = np.random.default_rng(0).normal(size=(30, 2)) if pol.n_features else None
    for other in (loaded, any_kind):
        np.testing.assert_array_equal(
            pol.sample(np.random.default_rng(42), 30, contexts=ctx),
            other.sample(np.random.default_rng(42), 30, contexts=ctx),
        )
        assert other.to_dict() == pol.to_dict()
    assert sorted(os.listdir(tmp_path)) == ["policy.json"]  # no temp files left behind
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT and data["version"] == VERSION
    assert data["kind"] == pol.kind


def test_save_overwrites_atomically(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    LinearGaussianPolicy([0.0], [[1.0]]).save(path)
    LinearGaussianPolicy([5.0], [[2.0]]).save(path)
    assert LinearGaussianPolicy.load(path).bias[0] == 5.0
    assert sorted(os.listdir(tmp_path)) == ["p.json"]


def _write(path: Path, data) -> Path:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


_DELETE = object()


def _mutations():
    g = LinearGaussianPolicy(MEAN3, COV3).to_dict()
    i = _contextual_is().to_dict()

    def edit(base, **changes):
        out = json.loads(json.dumps(base))
        for key, value in changes.items():
            if value is _DELETE:
                del out[key]
            else:
                out[key] = value
        return out

    non_pd = (-np.eye(3)).tolist()
    return [
        ("format", edit(g, format="something.else"), "format"),
        ("version", edit(g, version=2), "version"),
        ("version_missing", edit(g, version=_DELETE), "version"),
        ("kind", edit(g, kind="neural_net"), "kind"),
        ("missing_cov", edit(g, cov=_DELETE), "cov: missing"),
        ("cov_shape", edit(g, cov=[[1.0, 0.0], [0.0, 1.0]]), "cov: expected shape"),
        ("ragged", edit(g, cov=[[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]]), "cov"),
        ("cov_not_pd", edit(g, cov=non_pd), "cov: .*positive definite"),
        ("mean_null", edit(g, mean=[0.0, None, 1.0]), "mean"),
        ("mean_string", edit(g, mean="abc"), "mean"),
        ("n_params", edit(g, n_params=4), "mean: expected shape"),
        ("shrinkage_str", edit(g, shrinkage="lots"), "shrinkage"),
        ("is_weights_neg", edit(i, weights=[-1.0] + i["weights"][1:]), "weights: .*negative"),
        ("is_weights_len", edit(i, weights=i["weights"][:-1]), "weights: expected shape"),
        ("is_ctx_missing", edit(i, context_bandwidth=_DELETE), "context_bandwidth: missing"),
        ("is_bw_not_pd", edit(i, bandwidth=non_pd), "bandwidth: .*positive definite"),
        ("is_max_particles", edit(i, max_particles=2), "max_particles"),
        ("is_n_particles_bool", edit(i, n_particles=True), "n_particles"),
        ("not_object", [1, 2, 3], "JSON object"),
    ]


@pytest.mark.parametrize("case", _mutations(), ids=lambda c: c[0])
def test_malformed_documents_raise_policy_format_error(tmp_path: Path, case) -> None:
    _, doc, pattern = case
    path = _write(tmp_path / "bad.json", doc)
    with pytest.raises(PolicyFormatError, match=pattern):
        load_policy(path)
    if isinstance(doc, dict) and doc.get("kind") in ("linear_gaussian", "importance_sampling"):
        cls = LinearGaussianPolicy if doc["kind"] == "linear_gaussian" else ImportanceSamplingPolicy
        with pytest.raises(PolicyFormatError, match=pattern):
            cls.load(path)
        with pytest.raises(PolicyFormatError, match=pattern):
            policy_from_dict(doc)


def test_nan_and_truncated_files_raise_policy_format_error(tmp_path: Path) -> None:
    good = LinearGaussianPolicy(MEAN3, COV3)
    text = json.dumps(good.to_dict())
    nan_text = text.replace(json.dumps(MEAN3[1]), "NaN", 1)
    assert "NaN" in nan_text
    with pytest.raises(PolicyFormatError, match="mean: .*non-finite"):
        load_policy(_write(tmp_path / "nan.json", nan_text))
    inf_cov = json.loads(text)
    inf_cov["cov"][0][0] = 1e400  # json.dumps writes Infinity
    with pytest.raises(PolicyFormatError, match="cov: .*non-finite"):
        load_policy(_write(tmp_path / "inf.json", json.dumps(inf_cov)))
    for cut in (0, 1, len(text) // 2, len(text) - 1):
        with pytest.raises(PolicyFormatError, match="not valid JSON"):
            load_policy(_write(tmp_path / f"cut{cut}.json", text[:cut]))
    (tmp_path / "binary.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PolicyFormatError):
        load_policy(tmp_path / "binary.json")


def test_loading_wrong_kind_via_class_names_kinds(tmp_path: Path) -> None:
    path = tmp_path / "is.json"
    _contextual_is().save(path)
    with pytest.raises(PolicyFormatError, match="importance_sampling.*expected 'linear_gaussian'"):
        LinearGaussianPolicy.load(path)
    assert isinstance(load_policy(path), ImportanceSamplingPolicy)


def test_missing_file_is_an_os_error_not_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nope.json")


def test_saving_refuses_to_write_nan(tmp_path: Path) -> None:
    # Policies validate on construction, so a NaN can only appear via a hand-made dict.
    from creps_ros.core.policy_io import write_policy_file

    with pytest.raises(ValueError):
        write_policy_file(tmp_path / "x.json", {"mean": [float("nan")]})
    assert os.listdir(tmp_path) == []


def test_a_contextual_policy_is_refused_where_a_context_free_one_is_needed():
    from creps_ros.core.policies import context_free

    plain = LinearGaussianPolicy(np.zeros(6), np.eye(6))
    assert context_free(plain, "here") is plain
    contextual = LinearGaussianPolicy(np.zeros(6), np.eye(6), gain=np.zeros((6, 1)))
    with pytest.raises(ValueError, match="here: the policy has 1 context feature"):
        context_free(contextual, "here")
