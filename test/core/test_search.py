"""Algorithm 1 as ask/tell (creps_ros.core.search)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.problems import SafeRegionProblem
from creps_ros.core.search import ConstrainedREPS, CrepsSettings, run


def make_search(seed=0, **kw):
    settings = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=100, **kw)
    policy = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    return ConstrainedREPS(policy, settings, np.random.default_rng(seed))


def rollout(seed):
    problem = SafeRegionProblem()
    rng = np.random.default_rng(seed)
    return lambda om, ctx: problem.evaluate(om, ctx, rng)


def test_learning_improves_reward_and_safety():
    search = make_search()
    records = run(search, rollout(1), 10)
    assert records[-1].mean_reward > records[0].mean_reward + 0.2
    assert records[-1].mean_constraints[0] > records[0].mean_constraints[0] + 0.3
    assert all(r.result.kl <= 0.5 + 1e-6 for r in records)
    assert [r.iteration for r in records] == list(range(10))


def test_same_seed_same_run():
    a = run(make_search(3), rollout(4), 3)
    b = run(make_search(3), rollout(4), 3)
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.result.weights, rb.result.weights)
    c = run(make_search(5), rollout(4), 3)
    assert not np.array_equal(a[-1].result.weights, c[-1].result.weights)


def test_results_may_arrive_in_any_order():
    s1, s2 = make_search(7), make_search(7)
    problem = SafeRegionProblem(noise=0.0)
    for s, order in ((s1, 1), (s2, -1)):
        cands = s.ask(20)
        r, c = problem.evaluate(np.array([k.omega for k in cands]), None,
                                np.random.default_rng(0))
        for k, rr, cc in list(zip(cands, r, c, strict=True))[::order]:
            s.tell(k.id, rr, cc)
    a, b = s1.update(), s2.update()
    assert a.result.expected_reward == pytest.approx(b.result.expected_reward, rel=1e-12)
    np.testing.assert_allclose(s1.policy.mean(), s2.policy.mean(), rtol=1e-12)


def test_add_enters_an_outside_sample_exactly_as_ask_and_tell():
    """The real phase proposes and persists candidates one at a time and adds them later."""
    asked, added = make_search(11), make_search(11)
    problem = SafeRegionProblem(noise=0.0)
    cands = asked.ask(20)
    omegas = np.array([k.omega for k in cands])
    r, c = problem.evaluate(omegas, None, np.random.default_rng(0))
    for k, rr, cc in zip(cands, r, c, strict=True):
        asked.tell(k.id, rr, cc)
    for om, rr, cc, k in zip(omegas, r, c, cands, strict=True):
        got = added.add(om, rr, cc)
        assert got.log_density == pytest.approx(k.log_density, rel=1e-12)
    a, b = asked.update(), added.update()
    np.testing.assert_allclose(a.result.weights, b.result.weights, rtol=1e-9)
    np.testing.assert_allclose(asked.policy.mean(), added.policy.mean(), rtol=1e-9)
    with pytest.raises(ValueError, match="finite"):
        added.add(omegas[0], float("nan"), c[0])
    assert added.n_told == 0          # a refused sample leaves nothing behind


def test_tell_rejects_bad_results():
    s = make_search()
    cands = s.ask(3)
    with pytest.raises(KeyError):
        s.tell(999, 0.0, [1.0, 1.0])
    with pytest.raises(ValueError, match="constraint"):
        s.tell(cands[0].id, 0.0, [1.0])
    with pytest.raises(ValueError, match="finite"):
        s.tell(cands[0].id, float("nan"), [1.0, 1.0])
    s.tell(cands[0].id, 0.5, [1.0, 1.0])
    with pytest.raises(KeyError):
        s.tell(cands[0].id, 0.5, [1.0, 1.0])  # told twice
    with pytest.raises(RuntimeError):
        make_search().update()


def test_reuse_of_previous_batches_uses_importance_weights(monkeypatch):
    import creps_ros.core.search as search_mod

    seen = []
    real_solve = search_mod.solve

    def spy(*args, **kwargs):
        seen.append(kwargs.get("base_weights"))
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(search_mod, "solve", spy)
    search = make_search(reuse_batches=2)
    # the Gaussian each batch is drawn from (before the update), and the batches themselves
    gaussians, batches = [], []
    evaluate = rollout(2)

    def recording_rollout(omegas, contexts):
        gaussians.append((search.policy.mean().copy(), np.array(search.policy.cov)))
        batches.append(omegas.copy())
        return evaluate(omegas, contexts)

    records = run(search, recording_rollout, 4)
    assert records[0].result.weights.size == 100
    assert records[2].result.weights.size == 300  # two old batches + the new one
    assert all(r.result.kl <= 0.5 + 1e-6 for r in records)
    assert seen[0] is None  # nothing to re-use yet
    # the weights of update 2, computed independently: pi_now / pi_then with pi_now the
    # Gaussian batch 2 was drawn from and pi_then each sample's own, scaled to max 1
    omegas = np.concatenate(batches[:3])
    now = multivariate_normal(*gaussians[2])
    log_then = np.concatenate([multivariate_normal(*g).logpdf(b)
                               for g, b in zip(gaussians[:3], batches[:3], strict=True)])
    log_ratio = now.logpdf(omegas) - log_then
    expected = np.exp(log_ratio - log_ratio.max())
    w = np.asarray(seen[2])
    assert w.shape == (300,)
    np.testing.assert_allclose(w, expected, rtol=1e-8, atol=1e-300)
    # exactly 1 for the batch just drawn, varying for the samples of older policies
    np.testing.assert_allclose(w[200:], w[200], rtol=1e-9)
    assert np.std(w[:200] / w[200]) > 0.05


def test_contextual_policy_generalises_to_held_out_contexts():
    """Optimal omega depends linearly on a 1-D context; the learned gain transfers."""
    gain = np.array([1.0, -0.5])
    rng_eval = np.random.default_rng(11)

    def evaluate(om, ctx):
        target = ctx @ gain[None, :] + np.array([0.3, 0.1])
        r = -np.sum((om - target) ** 2, axis=1) + 0.01 * rng_eval.normal(size=len(om))
        return r, np.zeros((len(om), 0))

    settings = CrepsSettings(epsilon=0.5, min_expected=(), n_samples=200)
    policy = LinearGaussianPolicy(np.zeros(2), np.eye(2), gain=np.zeros((2, 1)))
    search = ConstrainedREPS(policy, settings, np.random.default_rng(0),
                             context_sampler=lambda rng, n: rng.uniform(-1, 1, size=(n, 1)))
    run(search, evaluate, 25)
    held_out = np.array([[-0.9], [-0.3], [0.45], [0.95]])
    expected = held_out @ gain[None, :] + np.array([0.3, 0.1])
    np.testing.assert_allclose(search.policy.mean(held_out), expected, atol=0.1)
