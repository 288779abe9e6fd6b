"""Constrained REPS: the sample-based dual (paper eq. 3-11) and one policy update.

Problem, for samples i = 1..N drawn from q (uniform, or given importance weights)::

    max_p  sum_i p_i R_i
    s.t.   KL(p || q)            <= epsilon
           sum_i p_i C_ij        >= b_j          for every constraint j
           sum_i p_i phi_i        = phi_hat      (context feature matching)
           sum_i p_i              = 1

``b`` is what users mean: the *minimum expected value* of each constraint
(e.g. expected safety >= 0.8). The paper writes the same bound as
``sum p (1 - C) <= delta``, i.e. ``delta = 1 - b``.

The solution is ``p_i ∝ q_i exp((R_i + gamma·C_i - theta·phi_i) / eta)`` with
the multipliers minimising the convex dual

    g(eta, gamma, theta) = eta*epsilon + theta·phi_hat - gamma·b
                           + eta * log sum_i q_i exp((R_i + gamma·C_i - theta·phi_i) / eta)

over eta > 0, gamma >= 0, theta free. (The paper's ``-gamma^T 1`` inside the
exponent and ``+gamma^T delta`` outside are the same thing written with delta.)

Infeasibility is the normal case early in learning: no reweighting within the
KL ball may reach the bounds, and the dual is then unbounded below. It is settled
explicitly first (*phase 1*), with the least-KL distribution that meets a set of
bounds (its I-projection: ``p ∝ q exp(gamma·C - theta·phi)``, a smooth dual without
eta, whose iterates certify either answer early: weights that meet the bounds
within the ball, or a dual value proving that none exist).

When not every bound can be met the rule is lexicographic, in the priority order of
``SolverOptions.priority`` (the given order by default: safety first). Each bound
that can be met while every earlier one is kept is kept as a hard constraint; one
that cannot is pushed as far as the trust region allows (its expected value
maximised within the KL ball with the earlier ones kept) and held there for the
later ones. The update then returns that distribution flagged ``feasible=False``:
it never gives up a bound it can keep to chase one it cannot, and never reports
diverged multipliers.

Numerics: the solver works on rewards and constraints normalised by their
spread under q and on whitened, centred context features (constant or collinear
feature directions are dropped: matching them is implied by normalisation), so
one tolerance serves any reward scale; results are mapped back to raw units.
Log-sum-exp always subtracts the maximum. As a last guard the returned weights
are tempered towards q if the solver tolerance left KL above epsilon, so the
KL bound is never violated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy.optimize import linprog

from creps_ros.core.dual import (
    PerspectiveLse,
    dual_value_and_grad,
    i_projection,
    kl_divergence,
    temper_to_kl,
    tilted,
)
from creps_ros.core.newton import NewtonResult, in_log_eta_and_ratios, projected_newton

__all__ = ["CrepsResult", "SolverOptions", "UpdateStatus", "dual_value_and_grad",
           "kl_divergence", "lexicographic_accuracy", "solve"]


@dataclass(frozen=True)
class SolverOptions:
    """Numerical settings of the dual solver (defaults suit any reward scale)."""

    max_iterations: int = 300
    #: projected-gradient tolerance in normalised units (rewards / constraints in std units)
    gradient_tolerance: float = 1e-9
    #: a constraint counts as met if its expected value is >= bound - this (raw units x spread)
    feasibility_tolerance: float = 1e-7
    eta_min: float = 1e-8
    eta_max: float = 1e8
    gamma_max: float = 1e8
    #: largest change of any solver variable in one Newton step (log eta, multipliers)
    max_step: float = 3.0
    #: constraint indices, most important first, for an update that cannot meet every
    #: bound (the rest follow in their own order): a bound is given up only if it cannot
    #: be met while every bound before it is kept. Default: the given order.
    priority: tuple[int, ...] = ()


class UpdateStatus(StrEnum):
    """How an update ended (a ``str``: compares equal to its value, serialises as it)."""

    #: the reward optimum within the bounds (Newton on the dual)
    OPTIMAL = "optimal"
    #: the KL bound does not bind: the linear program's optimum closest to q
    OPTIMAL_LP = "optimal_lp"
    #: valid (KL, bounds, features) but Newton stopped short of its tolerance
    SUBOPTIMAL = "suboptimal"
    #: the bounds are met but the reward optimum was not found: the phase-1 distribution
    BOUNDARY = "boundary"
    #: q already met the bounds and no better answer validated: q itself
    PRIOR = "prior"
    #: one sample (or one with weight): the only distribution there is
    SINGLE_SAMPLE = "single_sample"
    #: not every bound can be met within the KL ball (see the module docstring)
    INFEASIBLE = "infeasible"
    #: the reward optimum needed eta below its noise floor (``eta_floor``): the rewards
    #: differ by no more than their noise allows to follow, so eta is held at the floor
    #: and the KL bound is not spent (docs/method.md, "Small noisy batches")
    NOISE_FLOOR = "noise_floor"


@dataclass(frozen=True)
class CrepsResult:
    """Outcome of one CREPS update.

    ``weights`` are the new sample probabilities p_i (non-negative, summing to 1).
    When ``feasible`` is True they solve the problem above and
    ``p ∝ q exp((R + gamma·C - theta·phi) / eta)``. When it is False (``status ==
    'infeasible'``) they keep every bound that can be kept and push the others as
    far as the KL bound allows, in priority order (module docstring), with
    ``p ∝ q exp((gamma·C - theta·phi) / eta)`` (no reward term); ``extra`` lists
    the unreachable constraints, each constraint's margin in standard
    deviations under q (``best_margin`` is the smallest) and, as ``accuracy`` (raw
    units), what the update guarantees for each constraint: a kept bound met within
    it, a given-up one within it of its lexicographic best
    (:func:`lexicographic_accuracy`).
    """

    weights: np.ndarray
    eta: float
    gamma: np.ndarray
    theta: np.ndarray
    kl: float
    epsilon: float
    expected_reward: float
    expected_constraints: np.ndarray
    min_expected: np.ndarray
    prior_expected_constraints: np.ndarray
    effective_sample_size: float
    feasible: bool
    status: UpdateStatus
    message: str
    iterations: int
    #: smallest margin (expected value - bound, in standard deviations of the
    #: constraint under q) of the phase-1 distribution; None when phase 1 was not
    #: needed (q already met every bound)
    best_margin: float | None = None
    dual_value: float = float("nan")
    extra: dict = field(default_factory=dict)

    @property
    def constraint_slack(self) -> np.ndarray:
        """Expected constraint value minus its bound (>= 0 when met)."""
        return self.expected_constraints - self.min_expected

    def summary(self) -> str:
        cons = ", ".join(f"{v:.4f}>={b:.3f}" for v, b in zip(self.expected_constraints,
                                                            self.min_expected, strict=True))
        return (f"{self.status}: E[R]={self.expected_reward:.5g} E[C]=[{cons}] "
                f"KL={self.kl:.4g}/{self.epsilon:.4g} ESS={self.effective_sample_size:.1f} "
                f"eta={self.eta:.4g} iters={self.iterations}")


# --------------------------------------------------------------------------- dual


# --------------------------------------------------------------------------- helpers


def _as_2d(name: str, arr: object, n: int) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n},) or ({n}, k), got {np.shape(arr)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def _scaled_spread(values: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column (magnitude, std/magnitude) under q, safe from overflow at any scale.

    Columns are divided by their largest magnitude before squaring, so values up to
    the float limit work; a column is constant when its relative spread is at
    round-off level (std <= 1e-12 x max |v|), whatever its absolute scale.
    """
    mag = np.abs(values).max(axis=0)
    mag = np.where(mag > 0, mag, 1.0)
    v = values / mag
    mean = q @ v
    rel = np.sqrt(np.maximum(q @ (v - mean) ** 2, 0.0))
    return mag, rel


def _whiten_features(phi: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre phi at its q-mean and whiten; drop directions without variance.

    Columns are standardised first, so a feature with a tiny unit (1e-7 of another's
    spread) keeps its matching; then directions of the correlation matrix at
    round-off level (collinear or constant features) are dropped — matching them
    is implied by the others and by normalisation.
    Returns (whitened (N, k), phi_hat (d,), back-map (d, k)) with
    whitened = (phi - phi_hat) @ back_map.
    """
    phi_hat = q @ phi
    if phi.shape[1] == 0:
        return np.zeros((phi.shape[0], 0)), phi_hat, np.zeros((0, 0))
    mag, rel = _scaled_spread(phi, q)
    live = rel > 1e-12
    scale = np.where(live, mag * rel, 1.0)
    std = (phi - phi_hat) / scale
    std[:, ~live] = 0.0
    cov = std.T @ (std * q[:, None])
    vals, vecs = np.linalg.eigh(cov)
    keep = vals > 1e-10 * max(vals.max(), 1e-300)
    back = (vecs[:, keep] / np.sqrt(vals[keep])) / scale[:, None]
    back[~live, :] = 0.0
    return (phi - phi_hat) @ back, phi_hat, back


@dataclass
class _Normalised:
    """The problem in solver units: rewards and margins in spread units, features whitened."""

    log_q: np.ndarray
    q: np.ndarray
    rewards: np.ndarray      # (R - max R) / r_scale
    margins: np.ndarray      # (C - b) / c_scale
    features: np.ndarray     # whitened, centred
    r_scale: float
    r_max: float
    c_scale: np.ndarray
    phi_hat: np.ndarray
    phi_back: np.ndarray


def _solve_main(prob: _Normalised, epsilon: float, opts: SolverOptions,
                ratios0: np.ndarray | None = None,
                stop: Callable[[np.ndarray, bool], bool] | None = None,
                eta0: float | None = None) -> NewtonResult:
    """Reward dual over (log eta, gamma/eta, theta/eta); returns x = (eta, gamma, theta).

    ``ratios0`` warm-starts (gamma/eta, theta/eta), e.g. from the phase-1 solution.
    ``stop(x, creeping)`` receives x = (eta, gamma, theta) in solver units.
    """
    m = prob.margins.shape[1]
    k = prob.features.shape[1]
    lse = PerspectiveLse(prob.rewards, np.vstack((prob.margins.T, -prob.features.T)),
                         prob.log_q, epsilon)

    def fgh(x: np.ndarray):
        return lse(x[0], x[1:])

    def to_multipliers(x: np.ndarray) -> np.ndarray:
        eta = float(np.exp(x[0]))
        return np.concatenate(([eta], eta * x[1:]))

    inner = None if stop is None else (lambda x, creeping: stop(to_multipliers(x), creeping))
    # second-order REPS estimate: KL ~ Var(R)/(2 eta^2), and Var(R) = 1 in solver units
    r0 = np.zeros(m + k) if ratios0 is None else ratios0
    x0 = np.concatenate(([np.log(1.0 / np.sqrt(2.0 * epsilon) if eta0 is None else eta0)], r0))
    lower = np.concatenate(([np.log(opts.eta_min)], np.zeros(m), np.full(k, -np.inf)))
    upper = np.concatenate(([np.log(opts.eta_max)], np.full(m, opts.gamma_max),
                            np.full(k, np.inf)))
    res = projected_newton(in_log_eta_and_ratios(fgh), x0, lower, upper, opts, inner)
    res.x = to_multipliers(res.x)
    return res


def _solve_lp(prob: _Normalised, epsilon: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The KL-inactive limit (eta -> 0) as a linear program over the weights.

    When the trust region is wide compared with the number of samples (small N,
    large epsilon: a real-robot update with 10 episodes, say), the optimum sits at
    eta -> 0 and is a vertex that the exponential form cannot express. The same
    problem without the (inactive) KL constraint is an LP; its solution is used
    if it does respect KL <= epsilon (the caller checks). Returns (weights, gamma,
    theta) in solver units, or None.
    """
    n, m = prob.margins.shape
    k = prob.features.shape[1]
    a_eq = np.vstack((prob.features.T, np.ones((1, n))))
    b_eq = np.concatenate((np.zeros(k), [1.0]))
    res = linprog(-prob.rewards, A_ub=-prob.margins.T if m else None,
                  b_ub=np.zeros(m) if m else None, A_eq=a_eq, b_eq=b_eq,
                  bounds=[(0.0, 1.0)] * n, method="highs")
    if res.status != 0:
        return None
    w = np.clip(res.x[:n], 0.0, None)
    w = w / w.sum()
    # LP duals are the limit eta -> 0 of the CREPS multipliers (HiGHS reports
    # d objective / d rhs; the objective is -reward, hence the signs: the reward optimum
    # rises by theta per unit of the feature target, by -gamma per unit of margin)
    gamma = -np.asarray(res.ineqlin.marginals) if m else np.zeros(0)
    theta = -np.asarray(res.eqlin.marginals)[:k]
    return w, gamma[:m], theta


@dataclass
class _Answer:
    """A validated maximiser of one reward problem, multipliers in solver units."""

    w: np.ndarray
    eta: float            # 0 for an LP vertex (KL bound not binding)
    gamma: np.ndarray
    theta: np.ndarray
    status: str           # "optimal", "suboptimal", "optimal_lp" or "reached"
    message: str
    dual: float           # dual value in solver units (nan for an LP answer)


def _maximise(prob: _Normalised, epsilon: float, opts: SolverOptions,
              valid: Callable[[np.ndarray], bool], ratios0: np.ndarray | None = None,
              reached: Callable[[np.ndarray], bool] | None = None, eta0: float | None = None
              ) -> tuple[_Answer | None, int, str]:
    """max_p p·rewards s.t. KL <= epsilon, p·margins >= 0, features matched.

    Newton on the dual, and the LP when the KL bound does not bind (eta -> 0, a vertex
    the exponential form cannot express) or Newton fell short. Every answer must pass
    ``valid`` (KL, bounds, features to tolerance); the best valid one is returned, or
    None. With ``reached``, the run ends at the first iterate whose weights are valid
    and satisfy ``reached``: the caller only needs *a* distribution that gets there.
    Where the KL bound does not bind but the LP's vertex lies outside the KL ball (ties:
    other optimal points lie inside), the optimal point closest to q is used.
    Returns (answer, Newton iterations, solver message).
    """
    m = prob.margins.shape[1]
    lp_cache: list = []

    def weights(x: np.ndarray) -> np.ndarray:
        z = (prob.rewards + prob.margins @ x[1:1 + m] - prob.features @ x[1 + m:]) / x[0]
        return tilted(z, prob.log_q, 1.0)[0]

    def main_lp() -> bool:
        if not lp_cache:
            lp_cache.append(_solve_lp(prob, epsilon))
        return lp_cache[0] is not None and valid(lp_cache[0][0])

    early: list[_Answer] = []

    def stop(x: np.ndarray, creeping: bool) -> bool:
        if reached is not None:
            w_x = weights(x)
            if reached(w_x) and valid(w_x):
                early.append(_Answer(w_x, float(x[0]), x[1:1 + m].copy(), x[1 + m:].copy(),
                                     "reached", "target reached", float("nan")))
                return True
        # an LP optimum (KL dropped) that respects KL <= epsilon is optimal for the full
        # problem
        return creeping and main_lp()

    res = _solve_main(prob, epsilon, opts, ratios0, stop, eta0)
    if early:
        return early[0], int(res.nit), str(res.message)
    eta_n, gamma_n, theta_n = res.x[0], res.x[1:1 + m], res.x[1 + m:]
    z = (prob.rewards + prob.margins @ gamma_n - prob.features @ theta_n) / eta_n
    w, _ = temper_to_kl(z, prob.log_q, epsilon)
    answers: list[_Answer] = []
    at_cap = bool(m and np.any(gamma_n / eta_n >= 0.999 * opts.gamma_max))
    if valid(w) and not at_cap:
        answers.append(_Answer(w, float(eta_n), gamma_n, theta_n,
                               "optimal" if res.success else "suboptimal", str(res.message),
                               float(res.fun)))
    if eta_n <= 1e-6 or not res.success or not answers:
        if main_lp():
            w_lp, gamma_lp, theta_lp = lp_cache[0]
            answers.append(_Answer(w_lp, 0.0, gamma_lp, theta_lp, "optimal_lp",
                                   "KL bound not binding: solved as a linear program",
                                   float("nan")))
        elif lp_cache[0] is not None:
            w_lp, gamma_lp, theta_lp = lp_cache[0]
            target = float(w_lp @ prob.rewards) - 1e-9  # rewards in std units

            def optimal(p: np.ndarray) -> bool:
                return bool(p @ prob.rewards >= target) and valid(p)

            a = np.column_stack((prob.margins, prob.rewards - target))
            found, w_i, _ = i_projection(a, prob.features, prob.log_q, epsilon, opts,
                                          optimal)
            if found == "reached":
                answers.append(_Answer(w_i, 0.0, gamma_lp, theta_lp, "optimal_lp",
                                       "KL bound not binding: the linear program's optimum "
                                       "closest to the prior", float("nan")))
    best = max(answers, key=lambda a: float(a.w @ prob.rewards)) if answers else None
    return best, int(res.nit), str(res.message)


@dataclass
class _Phase1:
    """Outcome of the lexicographic phase 1 (solver units)."""

    w: np.ndarray
    eta: float
    gamma: np.ndarray     # multipliers of every constraint in the exponent of w
    theta: np.ndarray
    levels: np.ndarray    # margin each constraint was held at (0 = its bound)
    unreachable: list[int]
    iterations: int
    messages: list[str]


#: Margin [std units] beyond the square-root slack of a pushed level under which a later
#: bound counts as missed by far, and is settled by the pushed one without its own stage.
SETTLE_ROOM = 1e-3

#: How far an expected value may move [std units] per square root of the slack [std units]
#: given to a level held before it. Near the maximiser of a linear objective on the KL ball
#: a step d along the ball changes that objective by ~ d^2 / (2 rho) and any other expected
#: value by at most d (in std units, its gradient has norm <= 1), where rho ~ sqrt(2 eps) is
#: the ball's radius in the same units; a slack s therefore buys a later value at most
#: sqrt(2 rho s) = (8 eps)^(1/4) sqrt(s), which this factor bounds for every eps <= 1250.
SLACK_SENSITIVITY = 10.0


def lexicographic_accuracy(tol_margin: np.ndarray, order: list[int],
                           given_up: list[int]) -> np.ndarray:
    """What an infeasible update guarantees for each constraint [std units under q].

    A kept bound is met within its tolerance ``tol_margin[j]``. A given-up bound reaches
    its lexicographic best (its highest expected value within the KL ball with every
    earlier constraint held where the update left it) within ``2 tol_j`` (its own stage's
    tolerance, and the slack a later stage may take from it) plus
    ``SLACK_SENSITIVITY * sqrt(2 max tol_k)`` over the earlier constraints k (each was
    held up to two tolerances below its own best, which moves what the later ones can
    reach by the square root of that slack). A bound settled by an earlier pushed one
    (no stage of its own) is covered by the same figure.
    """
    acc = np.asarray(tol_margin, dtype=float).copy()
    for j in given_up:
        earlier = order[:order.index(j)]
        reach = SLACK_SENSITIVITY * np.sqrt(2.0 * float(np.max(tol_margin[earlier]))) \
            if earlier else 0.0
        acc[j] = 2.0 * tol_margin[j] + reach
    return acc


def _lexicographic_phase1(prob: _Normalised, epsilon: float, opts: SolverOptions,
                          order: list[int], valid_kl_features: Callable[[np.ndarray], bool],
                          tol_margin: np.ndarray, joint_beyond: bool = False) -> _Phase1:
    """Keep every bound the trust region can reach; push the others as far as it allows.

    Constraints are taken in priority ``order``. Each one that the current distribution
    misses gets a stage: maximise its margin within the KL ball while every constraint
    already taken stays at its level (0 for a bound that was met; the best reachable
    margin for one that was not). A stage stops as soon as the bound is met, so a
    feasible problem costs a few Newton steps per missed bound. Each stage starts from
    a distribution that satisfies every level already held, and keeps it if the stage
    finds nothing better, so no held level is ever given up. ``joint_beyond``: the caller
    proved that no distribution in the ball meets every bound at once (spares the last
    stage's reachability check when all earlier bounds were kept).
    """
    n, m = prob.margins.shape
    levels = np.zeros(m)
    held: list[int] = []
    unreachable: list[int] = []
    w, eta = prob.q.copy(), opts.eta_max  # no tilt yet
    gamma, theta = np.zeros(m), np.zeros(prob.features.shape[1])
    iterations, messages = 0, []
    for j in order:
        col = prob.margins[:, j]
        if w @ col >= -tol_margin[j]:
            held.append(j)  # met already: hold it at its bound
            continue
        spread = float(col.max() - col.min())
        if spread <= 1e-12 * max(1.0, float(np.abs(col).max())):
            # constant: nothing can change it, and nothing needs to hold it
            levels[j] = float(w @ col)
            unreachable.append(j)
            continue
        idx = np.asarray(held, dtype=int)

        def stage_valid(p: np.ndarray, idx: np.ndarray = idx) -> bool:
            return valid_kl_features(p) and bool(
                np.all(p @ prob.margins[:, idx] - levels[idx] >= -tol_margin[idx]))

        def met(p: np.ndarray, j: int = j) -> bool:
            return bool(p @ prob.margins[:, j] >= -tol_margin[j]) and stage_valid(p)

        # is the bound reachable with the held ones kept? (least-KL distribution that
        # meets them all, with an early certificate either way)
        held_margins = prob.margins[:, idx] - levels[idx]
        if joint_beyond and j == order[-1] and not unreachable:
            # every other bound is held at its bound: this is the joint problem, which
            # the caller already proved out of reach
            found = "beyond"
        else:
            found, w_i, y = i_projection(np.column_stack((held_margins, col)),
                                          prob.features, prob.log_q, epsilon, opts, met)
        messages.append(f"constraint {j}: {found}")
        if found == "reached":
            w, eta, theta = w_i, 1.0, y[idx.size + 1:]
            gamma = np.zeros(m)
            gamma[idx] = y[:idx.size]
            gamma[j] = y[idx.size]
            held.append(j)
            continue
        # not reachable: push it as far as the trust region allows, the held ones kept
        stage = _Normalised(
            log_q=prob.log_q, q=prob.q, rewards=col - col.max(), margins=held_margins,
            features=prob.features, r_scale=1.0, r_max=0.0, c_scale=np.ones(idx.size),
            phi_hat=prob.phi_hat, phi_back=prob.phi_back)
        warm = {}
        if idx.size and 0.0 < eta < opts.eta_max and np.any(gamma[idx] > 0):
            # start from the distribution that holds the earlier levels: their multipliers
            # as ratios, and a weak pull of the new objective (a large eta)
            warm = {"ratios0": np.concatenate((gamma[idx], theta)) / eta, "eta0": 10.0 * eta}
        ans, nit, msg = _maximise(stage, epsilon, opts, stage_valid, **warm)
        iterations += nit
        messages.append(f"constraint {j}: {ans.status if ans else 'no valid answer'} ({msg})")
        if ans is not None and ans.w @ col > w @ col:
            w, eta, theta = ans.w, ans.eta, ans.theta
            gamma = np.zeros(m)
            gamma[idx] = ans.gamma
            gamma[j] = 1.0  # the stage's objective enters the exponent with weight 1
        best = float(w @ col)
        held.append(j)
        if best >= -tol_margin[j]:
            levels[j] = 0.0
            continue
        # held a little below its best, so later stages keep room to move
        levels[j] = best - tol_margin[j]
        unreachable.append(j)
        rest = order[order.index(j) + 1:]
        if rest and ans is not None and w is ans.w and ans.status == "optimal" and \
                ans.eta > 0.0 and kl_divergence(w, prob.q) >= epsilon * (1.0 - 1e-6):
            # the KL bound binds: a linear objective has one maximiser on the (strictly
            # convex) ball, so every later constraint is settled too, up to what the
            # slack of the level just set lets it move (of the order of its square root).
            # Settled only where that cannot matter: a later bound met already, or missed
            # by far more than the slack allows; near its bound it gets its own stage.
            values = w @ prob.margins[:, rest]
            room = SETTLE_ROOM + SLACK_SENSITIVITY * np.sqrt(tol_margin[j])
            if np.all((values >= -tol_margin[rest]) | (values < -room)):
                for later, value in zip(rest, values.tolist(), strict=True):
                    messages.append(f"constraint {later}: settled by constraint {j}")
                    levels[later] = min(value, 0.0)
                    if value < -tol_margin[later]:
                        unreachable.append(later)
                break
    return _Phase1(w, eta, gamma, theta, levels, unreachable, iterations, messages)


# --------------------------------------------------------------------------- solve


def _normalise(rs: np.ndarray, cs: np.ndarray, phis: np.ndarray, q: np.ndarray,
               b: np.ndarray, opts: SolverOptions) -> tuple[_Normalised, np.ndarray]:
    """The problem in solver units, and the margin tolerance of each bound (std units).

    Rewards and margins in spread units under q, features centred and whitened;
    magnitudes are divided out before squaring, so no scale overflows.
    """
    m = cs.shape[1]
    r_mag, r_rel = _scaled_spread(rs[:, None], q)
    r_unit = rs / r_mag[0]
    r_rel_scale = float(r_rel[0]) if r_rel[0] > 1e-12 else 1.0
    r_scale = float(r_mag[0]) * r_rel_scale
    r_max = float(rs.max())
    if m:
        c_mag = np.maximum(np.abs(cs).max(axis=0), np.abs(b))
        c_mag = np.where(c_mag > 0, c_mag, 1.0)
        margins_unit = cs / c_mag - b / c_mag
        # spread of C / c_mag under q (_scaled_spread gives it as magnitude x relative)
        c_mag2, c_rel = _scaled_spread(cs / c_mag, q)
        fallback = np.maximum(np.abs(margins_unit).max(axis=0), 1e-300)
        c_rel_scale = np.where(c_rel > 1e-12, c_mag2 * c_rel, fallback)
        c_scale = c_mag * c_rel_scale
        margins = margins_unit / c_rel_scale
        # a bound is met within feasibility_tolerance (raw units), but never more loosely
        # than 1e-6 std nor more tightly than round-off (1e-9 std)
        tol_margin = np.clip(opts.feasibility_tolerance / c_scale, 1e-9, 1e-6)
    else:
        c_scale, margins, tol_margin = np.zeros(0), np.zeros((q.size, 0)), np.zeros(0)
    white, phi_hat, back = _whiten_features(phis, q)
    prob = _Normalised(log_q=np.log(q), q=q, rewards=(r_unit - r_unit.max()) / r_rel_scale,
                       margins=margins, features=white, r_scale=r_scale, r_max=r_max,
                       c_scale=c_scale, phi_hat=phi_hat, phi_back=back)
    return prob, tol_margin


def _checked_inputs(rewards: object, constraints: object, epsilon: float,
                    min_expected: object, features: object | None,
                    base_weights: object | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(rewards (N,), constraints (N, m), bounds (m,), features (N, d), q (N,) summing to
    1) from the caller's arguments; ValueError naming the argument on malformed input."""
    r = np.asarray(rewards, dtype=float)
    if r.ndim != 1 or r.size == 0:
        raise ValueError(f"rewards must be a non-empty 1-D array, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("rewards contain NaN or infinite values")
    n = r.size
    c = _as_2d("constraints", constraints, n)
    m = c.shape[1]
    b_in = np.asarray(min_expected, dtype=float).ravel()
    if (b_in.size not in ((1, m) if m else (0, 1))) or not np.all(np.isfinite(b_in)):
        raise ValueError(f"min_expected must be a finite scalar or have {m} entries, "
                         f"got {min_expected!r}")
    b = np.broadcast_to(b_in, (m,)).copy() if m else np.zeros(0)
    phi = np.zeros((n, 0)) if features is None else _as_2d("features", features, n)
    if not (np.isfinite(epsilon) and epsilon > 0):
        raise ValueError(f"epsilon must be a positive finite number, got {epsilon!r}")
    if base_weights is None:
        q_full = np.full(n, 1.0 / n)
    else:
        q_full = np.asarray(base_weights, dtype=float)
        if q_full.shape != (n,) or not np.all(np.isfinite(q_full)) or np.any(q_full < 0):
            raise ValueError(f"base_weights must be {n} finite non-negative values")
        if q_full.sum() <= 0:
            raise ValueError("base_weights must not all be zero")
        q_full = q_full / q_full.sum()

    return r, c, b, phi, q_full


def solve(
    rewards: object,
    constraints: object,
    *,
    epsilon: float,
    min_expected: object,
    features: object | None = None,
    base_weights: object | None = None,
    options: SolverOptions | None = None,
    eta_floor: float = 0.0,
) -> CrepsResult:
    """One CREPS update: new sample weights maximising expected reward under the bounds.

    Args:
        rewards: (N,) episodic rewards R_i.
        constraints: (N,) or (N, m) constraint values C_i (e.g. safety in {0, 1});
            (N, 0) for none.
        epsilon: KL bound, > 0.
        min_expected: scalar or (m,) minimum expected value of each constraint
            (``1 - delta`` in the paper's notation).
        features: optional (N, d) context features phi(s_i) to match.
        base_weights: optional (N,) non-negative importance weights of the samples
            (q_i ∝ base_weights); e.g. p_new/p_old for samples from an older policy.
        options: solver settings (``options.priority`` orders the constraints for an
            infeasible update).
        eta_floor: smallest temperature eta [reward units] the update may use (0: none).
            Where the reward optimum within the KL ball needs a smaller eta (rewards that
            differ by little), the answer is ``p ∝ q exp((R + gamma·C - theta·phi) /
            eta_floor)`` with the bounds still met (status ``noise_floor``): the price of
            KL in reward units never drops below the floor, so reward differences at the
            noise level do not buy a step (docs/method.md, "Small noisy batches").

    Returns:
        CrepsResult (see its docstring). Raises ValueError on malformed input.
    """
    opts = options or SolverOptions()
    if not (np.isfinite(eta_floor) and eta_floor >= 0):
        raise ValueError(f"eta_floor must be a finite number >= 0, got {eta_floor!r}")
    r, c, b, phi, q_full = _checked_inputs(rewards, constraints, epsilon, min_expected,
                                           features, base_weights)
    n, m = c.shape
    support = q_full > 0
    # column-major: every column-wise reduction and broadcast below runs along memory
    # (numpy handles an (N, k) C-ordered array with small k ~10x slower there)
    if support.all():  # the usual case: no copies
        q, rs, cs, phis = q_full, r, np.asfortranarray(c), np.asfortranarray(phi)
    else:
        q = q_full[support] / q_full[support].sum()
        rs, cs = r[support], np.asfortranarray(c[support])
        phis = np.asfortranarray(phi[support])
    prior_c = q @ cs

    def finish(w_support: np.ndarray, *, eta: float, gamma: np.ndarray, theta: np.ndarray,
               feasible: bool, status: UpdateStatus, message: str, iterations: int,
               best_margin: float | None, dual_value: float, extra: dict) -> CrepsResult:
        if w_support.size == n:
            w = w_support
        else:
            w = np.zeros(n)
            w[support] = w_support
        return CrepsResult(
            weights=w, eta=float(eta), gamma=np.asarray(gamma, float),
            theta=np.asarray(theta, float),
            kl=kl_divergence(w_support, q), epsilon=float(epsilon),
            expected_reward=float(w_support @ rs), expected_constraints=w_support @ cs,
            min_expected=b, prior_expected_constraints=prior_c,
            effective_sample_size=float(1.0 / np.sum(w_support ** 2)), feasible=feasible,
            status=status, message=message, iterations=iterations, best_margin=best_margin,
            dual_value=dual_value, extra=extra)

    d = phi.shape[1]
    if q.size == 1:
        ok = bool(np.all(cs[0] >= b - opts.feasibility_tolerance))
        return finish(np.ones(1), eta=np.inf, gamma=np.zeros(m), theta=np.zeros(d),
                      feasible=ok,
                      status=UpdateStatus.SINGLE_SAMPLE if ok else UpdateStatus.INFEASIBLE,
                      message="one sample: the only distribution is the sample itself",
                      iterations=0, best_margin=None, dual_value=float("nan"), extra={})

    prob, tol_margin = _normalise(rs, cs, phis, q, b, opts)
    r_scale, r_max, c_scale, back, white = (prob.r_scale, prob.r_max, prob.c_scale,
                                            prob.phi_back, prob.features)
    tol_feature = 1e-6  # whitened units: 1e-6 of the features' spread

    def valid(w: np.ndarray, check_bounds: bool = True) -> bool:
        """A candidate answer: within the KL ball, bounds met, features matched."""
        # (1e-12 relative: the two KL formulas used here differ in the last bits)
        return (kl_divergence(w, q) <= epsilon * (1.0 + 1e-12)
                and (not check_bounds or not m
                     or bool(np.all(w @ prob.margins >= -tol_margin)))
                and (not white.shape[1] or bool(np.all(np.abs(w @ white) <= tol_feature))))

    def raw_gamma(gamma_n: np.ndarray) -> np.ndarray:
        return r_scale * gamma_n / c_scale if m else np.zeros(0)

    iterations = 0
    best_margin: float | None = None
    phase1: _Phase1 | None = None
    if m and np.any(q @ prob.margins < -tol_margin):
        order = _priority_order(opts.priority, m)
        # the usual case first: every bound reachable at once (one least-KL solve)
        found, w_i, y = i_projection(prob.margins, prob.features, prob.log_q, epsilon, opts,
                                      valid)
        if found == "reached":
            phase1 = _Phase1(w_i, 1.0, y[:m], y[m:], np.zeros(m), [], 0,
                             ["all bounds: reached"])
        else:
            phase1 = _lexicographic_phase1(prob, epsilon, opts, order,
                                           lambda p: valid(p, check_bounds=False), tol_margin,
                                           joint_beyond=found == "beyond")
        iterations += phase1.iterations
        margins1 = phase1.w @ prob.margins
        best_margin = float(margins1.min())
        if phase1.unreachable:
            kept = [j for j in range(m) if j not in phase1.unreachable]
            return finish(
                phase1.w, eta=phase1.eta, gamma=phase1.gamma / c_scale,
                theta=back @ phase1.theta, feasible=False, status=UpdateStatus.INFEASIBLE,
                message=(f"no reweighting within KL <= {epsilon:g} meets every bound; "
                         f"kept bounds {kept}, pushed {phase1.unreachable} as far as the "
                         f"trust region allows (worst margin {best_margin:.4g} std)"),
                iterations=iterations, best_margin=best_margin, dual_value=float("nan"),
                extra={"phase1": phase1.messages, "unreachable": list(phase1.unreachable),
                       "margins_std": margins1.tolist(),
                       "accuracy": (c_scale * lexicographic_accuracy(
                           tol_margin, order, phase1.unreachable)).tolist()})

    ratios0 = None
    if phase1 is not None and 10.0 * opts.eta_min < phase1.eta < opts.eta_max:
        # phase 1 found the constraint shape p ∝ q exp((gamma·C - theta·phi)/eta)
        ratios0 = np.concatenate((phase1.gamma, phase1.theta)) / phase1.eta
    answer, nit, solver_message = _maximise(prob, epsilon, opts, valid, ratios0)
    iterations += nit
    extra: dict = {"solver_message": solver_message}
    if phase1 is not None:
        extra["phase1"] = phase1.messages
    if answer is not None and eta_floor > 0 and answer.eta < eta_floor / r_scale:
        floored = _at_eta_floor(prob, eta_floor / r_scale, epsilon, opts, valid)
        if floored is not None:
            w_f, gamma_f, theta_f = floored
            return finish(w_f, eta=eta_floor, gamma=raw_gamma(gamma_f),
                          theta=r_scale * (back @ theta_f), feasible=True,
                          status=UpdateStatus.NOISE_FLOOR,
                          message=f"eta held at its noise floor {eta_floor:.4g} (the reward "
                                  f"optimum needed {r_scale * answer.eta:.4g})",
                          iterations=iterations, best_margin=best_margin,
                          dual_value=float("nan"),
                          extra={**extra, "eta_unfloored": float(r_scale * answer.eta)})
        extra["eta_floor"] = "not applied: no distribution at the floor met the bounds"
    if answer is not None:
        if answer.status == "optimal_lp":
            eta, dual = 0.0, float(answer.w @ rs)
        else:
            eta, dual = r_scale * answer.eta, float(r_scale * answer.dual + r_max)
        return finish(answer.w, eta=eta, gamma=raw_gamma(answer.gamma),
                      theta=r_scale * (back @ answer.theta), feasible=True,
                      status=UpdateStatus(answer.status), message=answer.message,
                      iterations=iterations,
                      best_margin=best_margin, dual_value=dual, extra=extra)
    if phase1 is not None:
        # Feasible but the reward optimum was not found (the bounds are reachable only at
        # the edge of the KL ball, or the solver stalled): the phase-1 distribution meets
        # every bound and is the safe answer.
        return finish(phase1.w, eta=phase1.eta, gamma=phase1.gamma / c_scale,
                      theta=back @ phase1.theta, feasible=True, status=UpdateStatus.BOUNDARY,
                      message="reward optimum not found within the bounds; returned the "
                              "phase-1 distribution, which meets them",
                      iterations=iterations, best_margin=best_margin,
                      dual_value=float("nan"), extra=extra)
    # q itself meets every bound: staying put is always a valid answer
    return finish(q.copy(), eta=np.inf, gamma=np.zeros(m), theta=np.zeros(d),
                  feasible=True, status=UpdateStatus.PRIOR,
                  message=f"solver did not converge ({solver_message}); kept the prior "
                          "weights, which meet the bounds",
                  iterations=iterations, best_margin=None, dual_value=float("nan"),
                  extra=extra)


def _at_eta_floor(prob: _Normalised, eta: float, epsilon: float, opts: SolverOptions,
                  valid: Callable[[np.ndarray], bool]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The answer with eta held at ``eta`` (solver units): (weights, gamma, theta) or None.

    With eta fixed the problem is ``max p·R - eta KL(p || q)`` under the bounds, whose
    solution is the least-KL distribution meeting the bounds relative to the tilted
    ``q' ∝ q exp(R / eta)`` (an I-projection of q'), or q' itself when q' meets them.
    Without bounds or features, a q' outside the KL ball is tempered back into it (eta
    above the floor: the floor does not bind). None if no valid answer is found.
    """
    z = prob.rewards / eta
    m = prob.margins.shape[1]
    if not m and not prob.features.shape[1]:
        w, _ = temper_to_kl(z, prob.log_q, epsilon)
        return (w, np.zeros(0), np.zeros(0)) if valid(w) else None
    found, w, y = i_projection(prob.margins, prob.features, prob.log_q + z, np.inf, opts,
                               valid)
    if found != "reached":
        return None
    return w, eta * y[:m], eta * y[m:]


def _priority_order(priority: tuple[int, ...], m: int) -> list[int]:
    """Constraint indices most important first: ``priority``, then the rest in order."""
    if len(set(priority)) != len(priority) or any(not 0 <= j < m for j in priority):
        raise ValueError(f"priority must list distinct constraint indices below {m}, "
                         f"got {priority!r}")
    return [*priority, *(j for j in range(m) if j not in priority)]
