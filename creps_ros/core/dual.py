"""The CREPS dual (paper eq. 7-10), the solver's form of it, and the least-KL projection.

Everything here works on plain arrays; :mod:`creps_ros.core.creps` normalises the
problem, chooses which of these to solve, and validates the answers.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq

from creps_ros.core.newton import NewtonSettings, projected_newton

__all__ = ["dual_value_and_grad", "i_projection", "kl_divergence", "perspective_lse",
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
    mask = p > 0
    return float(np.sum(p[mask] * (np.log(p[mask]) - np.log(q[mask]))))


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


def perspective_lse(
    eta: float, y: np.ndarray, a0: np.ndarray, basis: np.ndarray, log_q: np.ndarray,
    epsilon: float,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """f(eta, y) = eta*epsilon + eta * log sum_i q_i exp((a0_i + basis_i·y) / eta).

    Both duals the solver needs have this form (with bounds and phi_hat folded
    into the normalisation). Returns value, gradient, Hessian over (eta, y) and
    the weights. The Hessian is closed form: (1/eta) Cov_w(basis) for y,
    -(1/eta^2) Cov_w(basis, A) across, Var_w(A)/eta^3 for eta.
    """
    basis_t = basis.T  # (k, N); contiguous when the caller passes basis in Fortran order
    adv = a0 + y @ basis_t
    z = adv / eta + log_q
    z_max = z.max()
    e = np.exp(z - z_max)
    s = e.sum()
    w = e / s
    log_sum = np.log(s) + z_max
    a_bar = w @ adv
    b_bar = basis_t @ w
    da = adv - a_bar
    db_t = basis_t - b_bar[:, None]
    wdb_t = db_t * w
    k = y.size
    grad = np.empty(k + 1)
    grad[0] = epsilon + log_sum - a_bar / eta
    grad[1:] = b_bar
    hess = np.empty((k + 1, k + 1))
    hess[0, 0] = (w @ (da * da)) / eta ** 3
    cross = -(wdb_t @ da) / eta ** 2
    hess[0, 1:] = cross
    hess[1:, 0] = cross
    hess[1:, 1:] = (wdb_t @ db_t.T) / eta
    return float(eta * epsilon + eta * log_sum), grad, hess, w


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
    basis_t = np.ascontiguousarray(np.hstack((a, -features)).T)  # (k, N)
    last: dict = {}

    def fgh(y: np.ndarray):
        z = y @ basis_t + log_q
        z_max = z.max()
        e = np.exp(z - z_max)
        s = e.sum()
        w = e / s
        mean = basis_t @ w
        db_t = basis_t - mean[:, None]
        last.update(y=y.copy(), f=float(np.log(s) + z_max), w=w)
        return last["f"], mean, (db_t * w) @ db_t.T, w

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
