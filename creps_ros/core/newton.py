"""Projected Newton for the small smooth convex duals of the CREPS update.

The duals have a handful of variables (log eta and one multiplier per constraint and
feature), so an exact Hessian is cheap and Newton converges in a few iterations to
machine precision, where L-BFGS-B with the same budget does not. The box handles
eta > 0 and gamma >= 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg.lapack import dposv

__all__ = ["NewtonResult", "NewtonSettings", "in_log_eta_and_ratios", "projected_newton"]


class NewtonSettings(Protocol):
    """What the Newton run reads of the solver options."""

    max_iterations: int
    gradient_tolerance: float
    max_step: float


@dataclass
class NewtonResult:
    x: np.ndarray
    fun: float
    nit: int
    success: bool
    message: str


def projected_newton(fgh, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                      opts: NewtonSettings,
                      stop: Callable[[np.ndarray, bool], bool] | None = None
                      ) -> NewtonResult:
    """Projected Newton method for a smooth convex function on a box.

    The few multipliers make an exact Hessian cheap; Newton converges in a
    handful of iterations to machine precision, which an L-BFGS-B run with the
    same budget does not (and its per-iteration overhead dominates at N = 1000).
    ``stop(x, creeping)`` is asked every iteration and ends the run when it returns
    True; ``creeping`` is set once when eta keeps shrinking with KL below epsilon (the
    optimum may be the eta -> 0 vertex, which Newton only approaches linearly, so the
    caller may solve it as an LP instead).
    """
    # (ndarray methods and Python floats throughout: with a handful of variables every
    # numpy module-level call costs more in dispatch than in arithmetic)
    x = x0.clip(lower, upper)
    f, g, h, _ = fgh(x)
    creep, x_prev0 = 0, x[0]
    tol = opts.gradient_tolerance
    for it in range(1, opts.max_iterations + 1):
        # eta shrinking step after step while KL < epsilon (dg/d log eta > 0): the optimum
        # may be the eta -> 0 vertex, which Newton only approaches linearly
        creep = creep + 1 if g[0] > 0 and it > 1 and x[0] < x_prev0 else 0
        x_prev0 = x[0]
        if stop is not None and stop(x, creep >= 8):
            return NewtonResult(x, f, it - 1, False, "stopped by the caller")
        if creep >= 8:
            creep = -10**9  # reported once
        free = ~(((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0)))
        gf = g[free]
        if not gf.size or abs(gf).max() <= tol:
            return NewtonResult(x, f, it - 1, True, "converged")
        hf = h[free][:, free]
        step = _newton_step(hf, gf)
        decrement = -float(gf @ step)
        if decrement <= 1e-20 * max(1.0, abs(f)):
            # Newton decrement at round-off level: nothing left to gain.
            return NewtonResult(x, f, it - 1, True, "converged (Newton decrement)")
        d = np.zeros_like(x)
        d[free] = step
        # trust-region-like cap: far from the optimum the local model is poor (the
        # Hessian vanishes as eta -> 0) and an uncapped step can land anywhere.
        biggest = float(abs(d).max()) / opts.max_step
        if biggest > 1.0:
            d /= biggest
        t = 1.0
        roundoff = 1e-14 * max(1.0, abs(f))
        while True:
            x_new = (x + t * d).clip(lower, upper)
            f_new, g_new, h_new, _ = fgh(x_new)
            # Armijo, with slack for round-off: near the optimum f is flat to machine
            # precision and a strict test would halve the step forty times for nothing
            if f_new == f_new and abs(f_new) != np.inf and \
                    f_new <= f + 1e-4 * float(g @ (x_new - x)) + roundoff:
                break
            t *= 0.5
            if t < 1e-12:
                return NewtonResult(x, f, it, True, "line search reached machine precision")
        if f - f_new <= roundoff:
            # f is flat to round-off here; keep going only while Newton still shrinks the
            # (projected) gradient, which f can no longer resolve
            if _projected_gradient(g_new, x_new, lower, upper) < \
                    0.5 * _projected_gradient(g, x, lower, upper):
                x, f, g, h = x_new, f_new, g_new, h_new
                continue
            best = (x_new, f_new) if f_new < f else (x, f)
            return NewtonResult(best[0], best[1], it, True, "converged (no further decrease)")
        x, f, g, h = x_new, f_new, g_new, h_new
    return NewtonResult(x, f, opts.max_iterations, False, "iteration limit reached")


def _newton_step(hf: np.ndarray, gf: np.ndarray) -> np.ndarray:
    """Solve hf step = -gf (LAPACK directly: numpy.linalg's per-call overhead dominates
    5x5 solves); regularise until positive definite; steepest descent as the last resort."""
    _, sol, info = dposv(hf, -gf)
    if info != 0:  # not positive definite to round-off: regularise until it is
        scale = max(float(abs(hf.diagonal()).max()), 1e-300)
        eye, reg = np.eye(hf.shape[0]), 1e-12 * scale
        for _ in range(30):
            _, sol, info = dposv(hf + reg * eye, -gf)
            if info == 0:
                break
            reg *= 10.0
    if info != 0 or not np.isfinite(sol).all() or float(gf @ sol) >= 0:
        return -gf
    return sol


def _projected_gradient(grad: np.ndarray, at: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray) -> float:
    """Largest gradient component not held by an active bound."""
    act = ((at <= lower) & (grad > 0)) | ((at >= upper) & (grad < 0))
    return float(abs(np.where(act, 0.0, grad)).max()) if grad.size else 0.0


def in_log_eta_and_ratios(fgh):
    """Re-express fgh(eta, y) in (u, r) with eta = exp(u) and y = eta * r.

    The exponent becomes R/eta + r·B: the ratios r fix the *shape* the
    constraints and features give the weights, u how much the reward tilts them.
    When a bound dominates the optimum runs off along the ray (eta, y) ~ t (a
    nearly flat valley of the original variables, where Newton crawls); in these
    variables it is a plain increase of u at fixed r, and the phase-1 solution
    gives r directly as a warm start.
    """

    def wrapped(x: np.ndarray):
        eta = float(np.exp(x[0]))
        r = x[1:]
        x_eta = np.concatenate(([eta], eta * r))
        f, g, h, w = fgh(x_eta)
        g_eta, g_y = g[0], g[1:]
        h_ee, h_ey, h_yy = h[0, 0], h[0, 1:], h[1:, 1:]
        grad = np.empty_like(g)
        grad[0] = eta * g_eta + eta * (r @ g_y)
        grad[1:] = eta * g_y
        hess = np.empty_like(h)
        hess[1:, 1:] = eta * eta * h_yy
        cross = eta * g_y + eta * eta * (h_ey + h_yy @ r)
        hess[0, 1:] = cross
        hess[1:, 0] = cross
        hess[0, 0] = grad[0] + eta * eta * (h_ee + 2.0 * (r @ h_ey) + r @ h_yy @ r)
        return f, grad, hess, w

    return wrapped
