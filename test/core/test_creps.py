"""Tests of the CREPS dual and update (creps_ros.core.creps)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from creps_ros.core.creps import (
    SolverOptions,
    dual_value_and_grad,
    solve,
)
from creps_ros.core.dual import perspective_lse
from test.core.oracle import (
    ORACLE_TOL,
    Lexicographic,
    OracleResult,
    lexicographic_constraints,
    solve_primal,
)

KL_TOL = 1e-6


def random_problem(rng: np.random.Generator, n: int, m: int = 1, d: int = 0):
    r = rng.normal(size=n)
    c = (rng.random((n, m)) < rng.uniform(0.2, 0.8, size=m)).astype(float)
    phi = rng.normal(size=(n, d))
    return r, c, phi


def trusted(oracle: OracleResult) -> OracleResult:
    """The oracle's answer where it is accurate; the test is skipped where it is not."""
    if not oracle.accurate:
        pytest.skip("the generic solver stopped at its reduced tolerances here")
    return oracle


def check_lexicographic(res, lex: Lexicographic, b: np.ndarray) -> int:
    """An infeasible update against the oracle, within the update's stated guarantee
    (``extra["accuracy"]``, docs/method.md) plus the oracle's own accuracy: a bound the
    oracle keeps is met, one it gives up is at the oracle's best. Returns how many
    constraints the oracle could judge (none after a stage it solved inaccurately)."""
    accuracy = np.asarray(res.extra["accuracy"]) + ORACLE_TOL
    judged = 0
    for j in range(b.size):
        if not lex.accurate[j]:
            continue
        if lex.reachable[j]:
            assert res.expected_constraints[j] >= b[j] - accuracy[j], j
        else:
            assert abs(res.expected_constraints[j] - lex.best[j]) <= accuracy[j], j
        judged += 1
    return judged


def dual_bound(res, r, c, b, phi, eps, q=None) -> float:
    """The dual function at the result's multipliers: an upper bound on the optimum.

    Weak duality: for any eta >= 0, gamma >= 0 and theta, g(eta, gamma, theta) bounds the
    expected reward of every feasible distribution from above (eta = 0 is the limit
    g = max_i advantage_i + ..., the dual of the problem without the KL bound). A feasible
    answer whose reward equals this bound is optimal: a certificate independent of any
    other solver.
    """
    n = r.size
    q = np.full(n, 1.0 / n) if q is None else q / q.sum()
    assert res.eta >= 0 and np.all(res.gamma >= 0)
    if res.eta > 0:
        return dual_value_and_grad(res.eta, res.gamma, res.theta, r, c, b, phi, eps,
                                   np.log(q))[0]
    adv = r + c @ res.gamma - phi @ res.theta
    return float(adv[q > 0].max() + res.theta @ (q @ phi) - res.gamma @ b)


def assert_certified_optimal(res, r, c, b, phi, eps, q=None, gap=1e-7):
    """Primal feasible, dual feasible, and (almost) no duality gap."""
    n = r.size
    q_n = np.full(n, 1.0 / n) if q is None else q / q.sum()
    assert res.feasible
    assert res.kl <= eps * (1 + 1e-12)
    assert np.all(res.weights @ c >= b - 1e-7)
    np.testing.assert_allclose(res.weights @ phi, q_n @ phi, atol=1e-7)
    bound = dual_bound(res, r, c, b, phi, eps, q)
    assert bound >= res.expected_reward - gap * max(1.0, np.abs(r).max())
    assert bound - res.expected_reward <= gap * max(1.0, np.abs(r).max()), (bound, res)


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
        return perspective_lse(x[0], x[1:], a0, basis, log_q, 0.2)[1]

    hess = perspective_lse(x0[0], x0[1:], a0, basis, log_q, 0.2)[2]
    h = 1e-6
    fd = np.array([(grad(x0 + h * e) - grad(x0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(hess, fd.T, rtol=1e-5, atol=1e-7)
    # value/gradient of the solver's function agree with the paper's dual
    v, g, _, _ = perspective_lse(x0[0], x0[1:], a0, basis, log_q, 0.2)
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
    oracle = trusted(solve_primal(r, c, b, phi, eps))
    assert res.feasible == (oracle.status == "optimal")
    if res.feasible:
        # optimal by its own certificate (no other solver's digits involved) ...
        assert_certified_optimal(res, r, c, b, phi, eps)
        # ... and the same optimum as the generic solver, to the generic solver's accuracy
        assert res.expected_reward == pytest.approx(oracle.value, abs=ORACLE_TOL)


@pytest.mark.parametrize("seed", range(12))
def test_feasible_updates_are_certified_optimal(seed):
    """Random sizes, constraints and features; both the Newton and the LP answers."""
    rng = np.random.default_rng(300 + seed)
    n, m, d = int(rng.choice([8, 30, 200])), int(rng.integers(1, 4)), int(rng.integers(0, 3))
    r, c, phi = random_problem(rng, n, m, d)
    eps = float(rng.choice([0.1, 0.5, 2.0]))
    b = c.mean(axis=0) - 0.05  # the prior meets every bound: always feasible
    res = solve(r, c, epsilon=eps, min_expected=b, features=phi)
    assert_certified_optimal(res, r, c, b, phi, eps)
    oracle = trusted(solve_primal(r, c, b, phi, eps))
    assert res.expected_reward == pytest.approx(oracle.value, abs=ORACLE_TOL)


def test_infeasible_fallback_maximises_constraint_within_kl():
    rng = np.random.default_rng(7)
    n = 15
    r = rng.normal(size=n)
    c = (rng.random(n) < 0.3).astype(float)
    eps = 0.05
    res = solve(r, c, epsilon=eps, min_expected=0.9)
    assert not res.feasible and res.status == "infeasible"
    # the best expected constraint within KL <= eps, solved directly
    best = trusted(solve_primal(c, np.zeros((n, 0)), np.zeros(0), np.zeros((n, 0)), eps))
    accuracy = res.extra["accuracy"][0] + ORACLE_TOL
    assert res.expected_constraints[0] == pytest.approx(best.value, abs=accuracy)
    assert res.kl <= eps + KL_TOL
    assert np.all(np.isfinite([res.eta, *res.gamma]))


def safety_against_limits() -> tuple[np.ndarray, np.ndarray]:
    """150 samples, 131 safe (prior safety 0.873 >= 0.8); within limits are 30 of the safe
    ones and all 19 unsafe ones, so within-limits 0.9 is out of reach within KL 0.5 and
    chasing it costs safety."""
    n = 150
    safe = np.zeros(n)
    safe[:131] = 1.0
    within = np.zeros(n)
    within[:30] = 1.0
    within[131:] = 1.0
    return np.random.default_rng(0).normal(size=n), np.column_stack([safe, within])


def test_infeasible_update_keeps_the_bound_it_can_keep():
    r, c = safety_against_limits()
    b, eps, none = np.array([0.8, 0.9]), 0.5, np.zeros((150, 0))
    res = solve(r, c, epsilon=eps, min_expected=b)
    assert not res.feasible and res.extra["unreachable"] == [1]
    assert res.expected_constraints[0] >= 0.8 - res.extra["accuracy"][0]  # (was 0.736)
    lex = lexicographic_constraints(c, b, none, eps, [0, 1])
    assert lex.reachable == [True, False]
    # within-limits pushed as far as the trust region allows with safety kept
    assert check_lexicographic(res, lex, b) == 2
    assert res.kl <= eps * (1 + 1e-12)


def test_priority_order_decides_which_bound_is_given_up():
    r, c = safety_against_limits()
    b, eps, none = np.array([0.8, 0.9]), 0.5, np.zeros((150, 0))
    res = solve(r, c, epsilon=eps, min_expected=b, options=SolverOptions(priority=(1, 0)))
    lex = lexicographic_constraints(c, b, none, eps, [1, 0])
    assert not res.feasible and lex.reachable == [False, False]
    assert lex.accurate[1]
    assert abs(res.expected_constraints[1] - lex.best[1]) <= \
        res.extra["accuracy"][1] + ORACLE_TOL
    with pytest.raises(ValueError, match="priority"):
        solve(r, c, epsilon=eps, min_expected=b, options=SolverOptions(priority=(0, 0)))


def test_lexicographic_fallback_agrees_with_the_generic_solver():
    """Random infeasible updates: each bound the oracle can keep (in priority order) is kept,
    each one it cannot is pushed to the oracle's best; both kinds occur in the set."""
    kinds = set()
    judged = total = 0
    for seed in range(16):
        rng = np.random.default_rng(500 + seed)
        n, m, d = int(rng.choice([10, 40, 150])), int(rng.integers(2, 4)), int(rng.integers(0, 2))
        _, c, phi = random_problem(rng, n, m, d)
        r = rng.normal(size=n)
        eps = float(rng.choice([0.1, 0.5]))
        b = np.clip(c.mean(axis=0) + rng.uniform(-0.1, 0.35, size=m), 0.05, 0.99)
        res = solve(r, c, epsilon=eps, min_expected=b, features=phi)
        lex = lexicographic_constraints(c, b, phi, eps, list(range(m)),
                                        holds=res.expected_constraints)
        assert res.feasible == all(lex.reachable), seed
        assert res.kl <= eps * (1 + 1e-12)
        if res.feasible:
            kinds.add("feasible")
            continue
        if any("settled by" in line for line in res.extra["phase1"]):
            kinds.add("settled")  # a pushed bound's unique maximiser fixed the later ones
        kinds.update("kept" if ok else "pushed" for ok in lex.reachable)
        judged += check_lexicographic(res, lex, b)
        total += m
    assert kinds == {"feasible", "kept", "pushed", "settled"}
    assert judged >= 0.8 * total  # the oracle could judge most of them


def test_a_later_bound_just_within_reach_of_a_pushed_one_gets_its_own_stage():
    """Was: once a pushed bound filled the KL ball, every later bound was settled by its
    maximiser, although the pushed level's slack leaves room of the order of its square
    root: a bound 1e-4 std below that maximiser's value was given up, not kept."""
    rng = np.random.default_rng(1)
    c, r = rng.normal(size=(200, 2)), rng.normal(size=200)
    b, eps = np.array([5.0, -0.0995531]), 0.1
    res = solve(r, c, epsilon=eps, min_expected=b)
    lex = lexicographic_constraints(c, b, np.zeros((200, 0)), eps, [0, 1],
                                    holds=res.expected_constraints)
    assert lex.reachable == [False, True]
    assert res.extra["unreachable"] == [0]
    assert res.expected_constraints[1] >= b[1] - res.extra["accuracy"][1]
    assert lex.accurate[0]
    assert abs(res.expected_constraints[0] - lex.best[0]) <= \
        res.extra["accuracy"][0] + ORACLE_TOL


def test_a_subnormal_base_weight_does_not_overflow_the_kl():
    """Was: KL(p || q) as log(p / q) overflowed to inf for q = 1e-320, every candidate
    looked outside the trust region and the update fell back to the prior."""
    res = solve([1000.0, 0.0, 1.0], np.zeros((3, 0)), epsilon=0.1, min_expected=[],
                base_weights=[1e-320, 0.5, 0.5])
    assert res.status == "optimal" and res.kl == pytest.approx(0.1, rel=1e-6)


def test_best_margin_is_in_standard_deviations_when_the_bound_is_above_every_sample():
    rng = np.random.default_rng(9)
    c = rng.uniform(0.0, 0.1, size=40)  # every value far below the bound 10
    res = solve(rng.normal(size=40), c, epsilon=0.1, min_expected=10.0)
    assert not res.feasible
    expected = (res.expected_constraints[0] - 10.0) / c.std()
    assert res.best_margin == pytest.approx(expected, rel=1e-9)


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


@pytest.mark.parametrize("offsets, feasible", [([0.05, 0.3, 0.02], False),
                                              ([0.01, 0.02, 0.01], True)])
def test_three_constraints(offsets, feasible):
    rng = np.random.default_rng(8)
    n = 400
    r, c, _ = random_problem(rng, n, m=3)
    b = c.mean(axis=0) + np.array(offsets)
    res = solve(r, c, epsilon=0.1, min_expected=b)
    assert res.feasible == feasible and res.best_margin is not None
    assert res.kl <= 0.1 + KL_TOL
    lex = lexicographic_constraints(c, b, np.zeros((n, 0)), 0.1, [0, 1, 2],
                                    holds=res.expected_constraints)
    assert all(lex.reachable) == feasible
    if feasible:
        assert_certified_optimal(res, r, c, b, np.zeros((n, 0)), 0.1)
    else:
        assert check_lexicographic(res, lex, b) == 3


@pytest.mark.parametrize("block", range(4))
def test_infeasible_updates_meet_their_stated_accuracy(block):
    """The guarantee of docs/method.md for an infeasible update, on random problems with
    three bounds (pushed, settled and kept ones): every given-up bound within
    ``extra["accuracy"]`` of its lexicographic best, every kept one met within it."""
    judged = total = 0
    for seed in range(40 * block, 40 * block + 40):
        rng = np.random.default_rng(1000 + seed)
        n = int(rng.choice([30, 100, 400]))
        eps = float(rng.choice([0.05, 0.1, 0.5, 2.0]))
        r, c, _ = random_problem(rng, n, m=3)
        b = np.minimum(c.mean(axis=0) + rng.uniform(0.0, 0.35, size=3), 0.99)
        res = solve(r, c, epsilon=eps, min_expected=b)
        if res.feasible:
            continue
        lex = lexicographic_constraints(c, b, np.zeros((n, 0)), eps, [0, 1, 2],
                                        holds=res.expected_constraints)
        judged += check_lexicographic(res, lex, b)
        total += 3
    # the draw gives infeasible problems, and the oracle can judge most of them
    assert total >= 30 and judged >= 0.8 * total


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
    oracle = trusted(solve_primal(r, c, b, phi, 0.5))
    assert res.feasible == (oracle.status == "optimal")
    if res.feasible:
        assert_certified_optimal(res, r, c, b, phi, 0.5)
        assert res.expected_reward == pytest.approx(oracle.value, abs=ORACLE_TOL)


def test_constant_unreachable_constraint_gives_no_numerical_warning():
    """All samples unsafe: the least-KL dual runs off to infinity along a flat direction,
    where the Newton step must stay finite (it used to divide inf by inf)."""
    r = np.array([0.71, 0.72, 0.58, 0.58, 0.69, 0.67, 0.84, 0.66, 0.71, 0.60])
    c = np.column_stack([np.zeros(10), np.ones(10)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = solve(r, c, epsilon=0.5, min_expected=[0.8, 0.9])
    assert not res.feasible and res.extra["unreachable"] == [0]
    # a sum of weights: exactly 1 only where the BLAS kernel happens to sum in blocks
    assert res.expected_constraints[1] == pytest.approx(1.0, abs=1e-15)
