"""The CREPS dual (paper eq. 7-10), the solver's form of it, and the least-KL projection.

Everything here works on plain arrays; :mod:`creps_ros.core.creps` normalises the
problem, chooses which of these to solve, and validates the answers.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq

from creps_ros.core.newton import NewtonSettings, projected_newton

__all__ = ["PerspectiveLse", "dual_value_and_grad", "i_projection", "kl_divergence",
           "perspective_lse",
           "temper_to_kl", "tilted"]


def dual_value_and_grad(
    eta: float,
    gamma: np.ndarray,
    theta: np.ndarray,
    rewards: np.ndarray,
    constraints: np.ndarray,
    min_expected: np.ndarray,
    features: np.ndarray,
    epsilon: float,
    log_q: np.ndarray,
    phi_hat: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The dual g and its analytic gradient (paper eq. 7-10), in raw units.

    ``log_q`` are the log base probabilities (log(1/N) for plain samples). Returns
    ``(g, dg/deta, dg/dgamma, dg/dtheta)``.
    """
    if phi_hat is None:
        phi_hat = np.exp(log_q) @ features
    advantage = rewards + constraints @ gamma - features @ theta
    z = advantage / eta + log_q
    z_max = z.max()
    e = np.exp(z - z_max)
    s = e.sum()
    w = e / s
    log_sum = np.log(s) + z_max
    g = eta * epsilon + theta @ phi_hat - gamma @ min_expected + eta * log_sum
    d_eta = epsilon + log_sum - (w @ advantage) / eta
    d_gamma = w @ constraints - min_expected
    d_theta = phi_hat - w @ features
    return float(g), float(d_eta), d_gamma, d_theta


def kl_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """KL(p || q) for discrete distributions on the same samples (0 log 0 = 0)."""
    # log p - log q rather than log(p / q): the ratio overflows for a subnormal q
    pos = p > 0
    with np.errstate(divide="ignore"):  # p > 0 where q = 0: infinite, as it should be
        log_ratio = np.log(p, out=np.zeros_like(p, dtype=float), where=pos)
        log_ratio -= np.log(q, out=np.zeros_like(log_ratio), where=pos)
    return float(p @ log_ratio)


def tilted(z: np.ndarray, log_q: np.ndarray, alpha: float) -> tuple[np.ndarray, float]:
    """Weights p ∝ q exp(alpha z) and KL(p || q), stable for any scale of z."""
    y = alpha * z + log_q
    y_max = y.max()
    e = np.exp(y - y_max)
    s = e.sum()
    w = e / s
    # log(p/q) = alpha z - log sum q exp(alpha z)
    log_ratio = alpha * z - (np.log(s) + y_max)
    return w, float(max(w @ log_ratio, 0.0))


def temper_to_kl(z: np.ndarray, log_q: np.ndarray, epsilon: float) -> tuple[np.ndarray, float]:
    """Weights p_a ∝ q exp(a z) with the largest a in [0, 1] whose KL <= epsilon.

    KL(p_a || q) increases monotonically in a (its derivative is a Var_a(z)), so
    a bracketing root finder finds it; this guard makes the KL bound hold exactly
    whatever tolerance the dual solver stopped at.
    """
    w, kl = tilted(z, log_q, 1.0)
    if kl <= epsilon:
        return w, 1.0
    alpha = brentq(lambda a: tilted(z, log_q, a)[1] - epsilon, 0.0, 1.0, xtol=1e-14)
    for _ in range(60):
        w, kl = tilted(z, log_q, alpha)
        if kl <= epsilon:
            break
        alpha *= 1.0 - 1e-9
    return w, alpha


class PerspectiveLse:
    """f(eta, y) = eta*epsilon + eta * log sum_i q_i exp((a0_i + basis_i·y) / eta).

    Both duals the solver needs have this form (with bounds and phi_hat folded into the
    normalisation). A call returns value, gradient, Hessian over (eta, y) and the
    weights. The Hessian is closed form: (1/eta) Cov_w(basis) for y,
    -(1/eta^2) Cov_w(basis, A) across, Var_w(A)/eta^3 for eta.

    The (k, N) and (N,) work arrays are allocated once per problem: at N = 10000 a
    fresh (k, N) temporary per call (too large for the allocator's free lists) costs
    more in page faults than the arithmetic: 370 -> 125 us per call there.
    """

    def __init__(self, a0: np.ndarray, basis_t: np.ndarray, log_q: np.ndarray,
                 epsilon: float) -> None:
        #: (k, N): one row per basis direction (copied only if not C-contiguous)
        self._basis_t = np.ascontiguousarray(basis_t, dtype=float)
        self._a0 = np.asarray(a0, dtype=float)
        self._log_q = log_q
        self._epsilon = float(epsilon)
        k, n = self._basis_t.shape
        self._adv = np.empty(n)
        self._da = np.empty(n)
        self._db_t = np.empty((k, n))
        self._wdb_t = np.empty((k, n))

    def __call__(self, eta: float, y: np.ndarray
                 ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        basis_t, adv, da, db_t = self._basis_t, self._adv, self._da, self._db_t
        k = basis_t.shape[0]
        if k:
            np.dot(y, basis_t, out=adv)
            np.add(adv, self._a0, out=adv)
        else:
            adv[:] = self._a0
        z = adv / eta
        z += self._log_q
        z_max = z.max()
        z -= z_max
        w = np.exp(z, out=z)
        s = w.sum()
        w /= s
        log_sum = np.log(s) + z_max
        a_bar = float(w @ adv)
        b_bar = basis_t @ w
        np.subtract(adv, a_bar, out=da)
        np.subtract(basis_t, b_bar[:, None], out=db_t)
        grad = np.empty(k + 1)
        grad[0] = self._epsilon + log_sum - a_bar / eta
        grad[1:] = b_bar
        hess = np.empty((k + 1, k + 1))
        wda = w * da
        hess[0, 0] = float(wda @ da) / eta ** 3
        cross = -(db_t @ wda) / eta ** 2
        hess[0, 1:] = cross
        hess[1:, 0] = cross
        hess[1:, 1:] = (np.multiply(db_t, w, out=self._wdb_t) @ db_t.T) / eta
        return float(eta * self._epsilon + eta * log_sum), grad, hess, w


def perspective_lse(
    eta: float, y: np.ndarray, a0: np.ndarray, basis: np.ndarray, log_q: np.ndarray,
    epsilon: float,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """One evaluation of :class:`PerspectiveLse` (value, gradient, Hessian, weights);
    ``basis`` is (N, k)."""
    return PerspectiveLse(a0, np.asarray(basis, dtype=float).T, log_q, epsilon)(eta, y)


def i_projection(a: np.ndarray, features: np.ndarray, log_q: np.ndarray, epsilon: float,
                  opts: NewtonSettings, accept: Callable[[np.ndarray], bool]
                  ) -> tuple[str, np.ndarray, np.ndarray]:
    """The distribution closest to q (least KL) with p·a_k >= 0 for all k and p·features = 0.

    Its dual is smooth and needs no eta: minimise f(y) = log sum_i q_i exp(a_i·g - phi_i·t)
    over y = (g >= 0, t), with p ∝ q exp(a·g - phi·t) and min KL = -min f. Both answers
    come with a certificate and end the run early: ``"reached"`` as soon as the weights of
    an iterate pass ``accept`` (the caller's check of KL <= epsilon and the constraints),
    ``"beyond"`` as soon as f(y) < -epsilon, which proves (weak duality) that no
    distribution within the KL ball meets the constraints. ``"unknown"`` if neither
    happened. Returns (outcome, weights, y).
    """
    k_a = a.shape[1]
    basis_t = np.vstack((a.T, -features.T))  # (k, N), C-contiguous
    last: dict = {}
    db_t, wdb_t = np.empty_like(basis_t), np.empty_like(basis_t)  # work arrays, see above

    def fgh(y: np.ndarray):
        z = y @ basis_t
        z += log_q
        z_max = z.max()
        z -= z_max
        w = np.exp(z, out=z)
        s = w.sum()
        w /= s
        mean = basis_t @ w
        np.subtract(basis_t, mean[:, None], out=db_t)
        last.update(y=y.copy(), f=float(np.log(s) + z_max), w=w)
        return last["f"], mean, np.multiply(db_t, w, out=wdb_t) @ db_t.T, w

    def outcome(y: np.ndarray) -> str | None:
        if "y" not in last or not np.array_equal(last["y"], y):
            fgh(y)
        if accept(last["w"]):
            return "reached"
        if last["f"] < -epsilon * (1.0 + 1e-9):
            return "beyond"
        return None

    k = basis_t.shape[0]
    lower = np.concatenate((np.zeros(k_a), np.full(k - k_a, -np.inf)))
    upper = np.full(k, opts.gamma_max)
    upper[k_a:] = np.inf
    res = projected_newton(fgh, np.zeros(k), lower, upper, opts,
                            lambda y, _creeping: outcome(y) is not None)
    found = outcome(res.x)
    return found or "unknown", last["w"], res.x
