"""Tests of the CREPS dual and update (creps_ros.core.creps)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from creps_ros.core.creps import (
    _perspective_lse,
    dual_value_and_grad,
    kl_divergence,
    solve,
)

KL_TOL = 1e-6


def random_problem(rng: np.random.Generator, n: int, m: int = 1, d: int = 0):
    r = rng.normal(size=n)
    c = (rng.random((n, m)) < rng.uniform(0.2, 0.8, size=m)).astype(float)
    phi = rng.normal(size=(n, d))
    return r, c, phi


def primal_slsqp(r, c, b, phi, eps, q=None):
    """Direct solve of the primal over the weights (small N only)."""
    n = r.size
    q = np.full(n, 1.0 / n) if q is None else q
    phi_hat = q @ phi
    cons = [
        {"type": "eq", "fun": lambda p: p.sum() - 1.0, "jac": lambda p: np.ones(n)},
        {
            "type": "ineq",
            "fun": lambda p: eps - np.sum(p * np.log(p / q)),
            "jac": lambda p: -(np.log(p / q) + 1.0),
        },
    ]
    for j in range(c.shape[1]):
        cons.append(
            {
                "type": "ineq",
                "fun": lambda p, j=j: p @ c[:, j] - b[j],
                "jac": lambda p, j=j: c[:, j],
            }
        )
    for k in range(phi.shape[1]):
        cons.append(
            {
                "type": "eq",
                "fun": lambda p, k=k: p @ phi[:, k] - phi_hat[k],
                "jac": lambda p, k=k: phi[:, k],
            }
        )
    res = minimize(
        lambda p: (-(p @ r), -r),
        q.copy(),
        jac=True,
        method="SLSQP",
        bounds=[(1e-12, 1.0)] * n,
        constraints=cons,
        options={"maxiter": 1000, "ftol": 1e-14},
    )
    return res


# ---------------------------------------------------------------- gradients


@pytest.mark.parametrize("seed", range(5))
def test_dual_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    n, m, d = 40, 2, 2
    r, c, phi = random_problem(rng, n, m, d)
    b = np.array([0.3, 0.4])
    log_q = np.log(rng.dirichlet(np.ones(n)))
    eta, gamma, theta = 0.7, np.array([0.3, 1.1]), np.array([0.2, -0.4])
    _, de, dg, dt = dual_value_and_grad(eta, gamma, theta, r, c, b, phi, 0.3, log_q)
    x0 = np.concatenate(([eta], gamma, theta))

    def f(x):
        return dual_value_and_grad(x[0], x[1:3], x[3:], r, c, b, phi, 0.3, log_q)[0]

    h = 1e-6
    fd = np.array([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(5)])
    np.testing.assert_allclose(np.concatenate(([de], dg, dt)), fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_solver_hessian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    n, k = 30, 3
    a0 = rng.normal(size=n)
    basis = rng.normal(size=(n, k))
    log_q = np.log(np.full(n, 1.0 / n))
    x0 = np.array([0.9, 0.2, -0.3, 0.5])

    def grad(x):
        return _perspective_lse(x[0], x[1:], a0, basis, log_q, 0.2)[1]

    hess = _perspective_lse(x0[0], x0[1:], a0, basis, log_q, 0.2)[2]
    h = 1e-6
    fd = np.array([(grad(x0 + h * e) - grad(x0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(hess, fd.T, rtol=1e-5, atol=1e-7)
    # value/gradient of the solver's function agree with the paper's dual
    v, g, _, _ = _perspective_lse(x0[0], x0[1:], a0, basis, log_q, 0.2)
    v2, de, dy, _ = dual_value_and_grad(
        x0[0], x0[1:], np.zeros(0), a0, basis, np.zeros(k), np.zeros((n, 0)), 0.2, log_q
    )
    assert v == pytest.approx(v2, rel=1e-12)
    np.testing.assert_allclose(g, np.concatenate(([de], dy + 0.0)), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- primal agreement


@pytest.mark.parametrize("seed", range(8))
def test_dual_solution_matches_direct_primal_solve(seed):
    rng = np.random.default_rng(100 + seed)
    n = 12
    r, c, phi = random_problem(rng, n, m=2, d=1)
    q_mean = c.mean(axis=0)
    b = np.minimum(q_mean + 0.05, 0.95)  # slightly above the prior: constraints active
    eps = 0.4
    res = solve(r, c, epsilon=eps, min_expected=b, features=phi)
    primal = primal_slsqp(r, c, b, phi, eps)
    p = primal.x
    primal_viol = max(
        np.max(b - p @ c),
        kl_divergence(p, np.full(n, 1 / n)) - eps,
        np.max(np.abs(p @ phi - phi.mean(axis=0))),
    )
    if res.feasible:
        # our weights are primal feasible ...
        assert res.kl <= eps + KL_TOL
        assert np.all(res.weights @ c >= b - 1e-7)
        np.testing.assert_allclose(res.weights @ phi, phi.mean(axis=0), atol=1e-7)
        # ... no feasible point of the direct solve is better, and where SLSQP
        # converged it found the same optimum
        if primal_viol < 1e-7:
            assert -primal.fun <= res.expected_reward + 1e-6
        if primal.success:
            assert res.expected_reward == pytest.approx(-primal.fun, abs=1e-5)
            np.testing.assert_allclose(res.weights, p, atol=1e-4)
        # strong duality: the dual value certifies optimality
        assert res.dual_value == pytest.approx(res.expected_reward, abs=1e-7)
    else:
        assert not primal.success or primal_viol > 1e-6


def test_infeasible_fallback_maximises_constraint_within_kl():
    rng = np.random.default_rng(7)
    n = 15
    r = rng.normal(size=n)
    c = (rng.random(n) < 0.3).astype(float)
    eps = 0.05
    res = solve(r, c, epsilon=eps, min_expected=0.9)
    assert not res.feasible and res.status == "infeasible"
    # the best expected constraint within KL <= eps, solved directly
    best = primal_slsqp(c, np.zeros((n, 0)), np.zeros(0), np.zeros((n, 0)), eps)
    assert res.expected_constraints[0] == pytest.approx(-best.fun, abs=1e-6)
    assert res.kl <= eps + KL_TOL
    assert np.all(np.isfinite([res.eta, *res.gamma]))


# ---------------------------------------------------------------- invariants


@pytest.mark.parametrize("shift", [-1e6, -3.0, 5.0, 1e8])
def test_invariant_to_constant_reward_shift(shift):
    rng = np.random.default_rng(3)
    r, c, phi = random_problem(rng, 200, m=1, d=2)
    a = solve(r, c, epsilon=0.3, min_expected=0.6, features=phi)
    b = solve(r + shift, c, epsilon=0.3, min_expected=0.6, features=phi)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-6, atol=1e-9)
    assert a.eta == pytest.approx(b.eta, rel=1e-6)


@pytest.mark.parametrize("scale", [1e-6, 1e3, 1e9])
def test_invariant_to_reward_scale(scale):
    rng = np.random.default_rng(4)
    r, c, _ = random_problem(rng, 300, m=1)
    a = solve(r, c, epsilon=0.3, min_expected=0.55)
    b = solve(r * scale, c, epsilon=0.3, min_expected=0.55)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-5, atol=1e-9)
    assert b.eta == pytest.approx(a.eta * scale, rel=1e-5)


def test_integer_importance_weights_equal_duplicated_samples():
    rng = np.random.default_rng(5)
    r, c, phi = random_problem(rng, 50, m=1, d=1)
    counts = rng.integers(1, 4, size=50)
    weighted = solve(r, c, epsilon=0.2, min_expected=0.5, features=phi, base_weights=counts)
    dup = solve(
        np.repeat(r, counts),
        np.repeat(c, counts, axis=0),
        epsilon=0.2,
        min_expected=0.5,
        features=np.repeat(phi, counts, axis=0),
    )
    assert weighted.expected_reward == pytest.approx(dup.expected_reward, rel=1e-6)
    summed = np.bincount(np.repeat(np.arange(50), counts), weights=dup.weights)
    np.testing.assert_allclose(weighted.weights, summed, atol=1e-8)


def test_feature_matching_and_unconstrained_kl_active():
    rng = np.random.default_rng(6)
    n = 500
    s = rng.uniform(-1, 1, size=(n, 2))
    r = -((rng.normal(size=n) - s[:, 0]) ** 2)
    phi = np.column_stack([s, np.ones(n), 2 * s[:, 0]])  # constant and collinear columns
    res = solve(r, np.zeros((n, 0)), epsilon=0.5, min_expected=[], features=phi)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.weights @ phi, phi.mean(axis=0), atol=1e-8)
    assert res.kl == pytest.approx(0.5, abs=1e-7)


def test_three_constraints_use_the_general_phase1():
    rng = np.random.default_rng(8)
    n = 400
    r, c, _ = random_problem(rng, n, m=3)
    b = c.mean(axis=0) + np.array([0.05, 0.3, 0.02])
    res = solve(r, c, epsilon=0.1, min_expected=b)
    assert res.kl <= 0.1 + KL_TOL
    assert res.best_margin is not None
    if res.feasible:
        assert np.all(res.expected_constraints >= b - 1e-6)


# ---------------------------------------------------------------- property-based

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def problems(draw):
    n = draw(st.integers(1, 60))
    m = draw(st.integers(0, 2))
    d = draw(st.integers(0, 2))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["random", "equal_rewards", "all_unsafe", "all_safe", "huge"]))
    r = rng.normal(size=n) * draw(st.sampled_from([1e-3, 1.0, 1e4]))
    c = (rng.random((n, m)) < rng.random()).astype(float)
    if kind == "equal_rewards":
        r = np.full(n, draw(finite))
    elif kind == "all_unsafe":
        c = np.zeros((n, m))
    elif kind == "all_safe":
        c = np.ones((n, m))
    elif kind == "huge":
        r = r * 1e12 + 1e15
    phi = rng.normal(size=(n, d))
    b = rng.uniform(0.0, 1.0, size=m)
    eps = draw(st.sampled_from([1e-3, 0.05, 0.1, 0.5, 2.0, 10.0]))
    q = rng.random(n) + 0.01 if draw(st.booleans()) else None
    return r, c, b, phi, eps, q


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_properties_hold_on_any_problem(prob):
    r, c, b, phi, eps, q = prob
    res = solve(r, c, epsilon=eps, min_expected=b, features=phi, base_weights=q)
    w = res.weights
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert res.kl <= eps + KL_TOL
    assert np.isfinite(res.eta) or r.size == 1
    assert np.all(np.isfinite(res.gamma)) and np.all(np.isfinite(res.theta))
    if res.feasible:
        assert np.all(res.expected_constraints >= b - 1e-6)
        assert res.status in ("optimal", "optimal_lp", "suboptimal", "boundary", "prior",
                              "single_sample")
        if phi.shape[1]:  # feature matching holds for every feasible answer
            q_n = np.full(r.size, 1 / r.size) if q is None else q / q.sum()
            spread = np.maximum(phi.std(axis=0), 1e-12)
            assert np.all(np.abs(w @ phi - q_n @ phi) <= 1e-5 * spread + 1e-12)
    else:
        assert res.status in ("infeasible", "inaccurate")
    if c.shape[1] and np.all(c.mean(axis=0) >= b) and q is None:
        assert res.feasible  # the prior itself satisfies the bounds
    if c.shape[1] and np.all(c == 0) and np.any(b > 0):
        assert not res.feasible  # nothing can make all-unsafe samples safe


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rewards": [1.0, np.nan]}, "rewards"),
        ({"rewards": []}, "rewards"),
        ({"constraints": [[1.0], [0.0], [1.0]]}, "constraints"),
        ({"constraints": [1.0, np.inf]}, "constraints"),
        ({"epsilon": 0.0}, "epsilon"),
        ({"epsilon": np.nan}, "epsilon"),
        ({"min_expected": [0.5, 0.5]}, "min_expected"),
        ({"features": [[1.0, 2.0]]}, "features"),
        ({"base_weights": [1.0, -1.0]}, "base_weights"),
        ({"base_weights": [0.0, 0.0]}, "base_weights"),
    ],
)
def test_malformed_input_gives_clear_error(kwargs, match):
    args = {"rewards": [1.0, 2.0], "constraints": [1.0, 0.0], "epsilon": 0.1, "min_expected": 0.5}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve(args.pop("rewards"), args.pop("constraints"), **args)


# ---------------------------------------------------------------- regressions (review)


def test_lp_vertex_answer_keeps_feature_matching():
    """N=10, d=3, eps=1: the KL bound does not bind; the LP answer must match features."""
    rng = np.random.default_rng(1)
    r, phi = rng.normal(size=10), rng.uniform(-1, 1, size=(10, 3))
    c = (rng.random((10, 1)) < 0.6).astype(float)
    res = solve(r, c, epsilon=1.0, min_expected=0.5, features=phi)
    assert res.feasible and res.status == "optimal_lp"
    np.testing.assert_allclose(res.weights @ phi, phi.mean(axis=0), atol=1e-9)
    assert res.eta == 0.0  # KL multiplier of a non-binding bound


def test_prior_that_meets_the_bound_is_never_reported_infeasible():
    rng = np.random.default_rng(4446)
    n, d, eps = int(rng.choice([5, 10, 20])), int(rng.choice([1, 2, 3])), float(
        rng.choice([0.1, 0.5, 1.0]))
    r, phi = rng.normal(size=n), rng.uniform(-1, 1, size=(n, d))
    c = (rng.random((n, 1)) < 0.6).astype(float)
    res = solve(r, c, epsilon=eps, min_expected=0.5, features=phi)
    assert res.prior_expected_constraints[0] >= 0.5
    assert res.feasible and res.expected_constraints[0] >= 0.5 - 1e-9


@pytest.mark.parametrize("scale", [1e160, 1e-160])
def test_extreme_constraint_scales(scale):
    rng = np.random.default_rng(5)
    r, c = rng.normal(size=50), (rng.random((50, 2)) < 0.5).astype(float)
    res = solve(r, c * scale, epsilon=0.3, min_expected=[0.5 * scale, 0.5 * scale])
    if res.feasible:
        assert np.all(res.expected_constraints / scale >= 0.5 - 1e-9)


def test_rewards_near_the_float_limit_and_tiny_reward_spreads():
    rng = np.random.default_rng(5)
    r, c = rng.normal(size=50), (rng.random((50, 1)) < 0.5).astype(float)
    rr = r.copy()
    rr[0], rr[1] = 1.7e308, -1.7e308
    res = solve(rr, c, epsilon=0.3, min_expected=0.5)
    assert res.kl <= 0.3 + 1e-9 and np.all(np.isfinite(res.weights))
    base = solve(r, c, epsilon=0.3, min_expected=0.5)
    tiny = solve(r * 1e-13, c, epsilon=0.3, min_expected=0.5)
    np.testing.assert_allclose(tiny.weights, base.weights, atol=1e-8)  # scale-free


def test_small_unit_feature_keeps_its_matching():
    rng = np.random.default_rng(3)
    s2 = rng.uniform(-1, 1, size=(500, 2))
    r = 3 * s2[:, 1] + 0.1 * rng.normal(size=500)
    res = solve(r, np.zeros((500, 0)), epsilon=0.5, min_expected=[],
                features=np.column_stack([s2[:, 0], 1e-7 * s2[:, 1]]))
    assert res.weights @ s2[:, 1] == pytest.approx(s2[:, 1].mean(), abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_three_constraints_agree_with_the_primal(seed):
    rng = np.random.default_rng(200 + seed)
    n = 14
    r, c, phi = random_problem(rng, n, m=3, d=0)
    b = np.minimum(c.mean(axis=0) + 0.04, 0.95)
    res = solve(r, c, epsilon=0.5, min_expected=b)
    primal = primal_slsqp(r, c, b, phi, 0.5)
    p = primal.x
    viol = max(np.max(b - p @ c), kl_divergence(p, np.full(n, 1 / n)) - 0.5)
    if res.feasible:
        assert np.all(res.weights @ c >= b - 1e-7) and res.kl <= 0.5 + 1e-9
        if viol < 1e-7:
            assert -primal.fun <= res.expected_reward + 1e-5
    elif primal.success:
        assert viol > 1e-7
