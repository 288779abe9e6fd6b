"""Linear-Gaussian upper-level policy ``omega ~ N(mean + gain @ phi(s), cov)``.

The standard C-REPS representation. :meth:`LinearGaussianPolicy.fit` is the weighted maximum
likelihood step that turns the CREPS sample weights ``p_i`` into the next policy; it is where
the numerics usually go wrong (docs/method.md):

* the covariance is taken around the *new* mean (not the old one, which would inflate it by the
  squared mean shift and slow convergence);
* weights concentrated on a few samples (small effective sample size) would give a singular
  maximum-likelihood covariance, so it is shrunk towards the previous covariance with a strength
  that grows as the ESS shrinks, and then eigenvalue-floored.

:meth:`LinearGaussianPolicy.fit_relative` measures the same refit relative to the current
policy: the change the CREPS weights make against the sampling weights, so uniform weights
leave the policy as it is (docs/method.md, "Small noisy batches").
"""

from __future__ import annotations

import math
from typing import Any, Self

import numpy as np
import scipy.linalg

from creps_ros.core import policy_io
from creps_ros.core.policy_io import KIND_LINEAR_GAUSSIAN, require
from creps_ros.core.upper_policy import (
    as_contexts,
    as_float_array,
    as_int,
    as_positive_float,
    as_spd_matrix,
    check_rng,
    effective_sample_size,
    floor_eigenvalues,
    frozen,
    normalise_weights,
    resolve_sample_count,
)

__all__ = ["LinearGaussianPolicy"]

_LOG_2PI = math.log(2.0 * math.pi)


class LinearGaussianPolicy(policy_io.PolicyFile):
    """Contextual Gaussian ``q(omega | phi) = N(mean + gain @ phi, cov)``.

    Parameters
    ----------
    mean:
        ``(n_params,)`` mean at ``phi = 0`` (the plain mean when there is no context).
        Stored as :attr:`bias` because :meth:`mean` is the context-dependent mean.
    cov:
        ``(n_params, n_params)`` symmetric positive-definite covariance.
    gain:
        ``(n_params, d)`` linear context gain; ``None`` means ``d = 0`` (no context).
    cov_floor:
        Absolute eigenvalue floor applied by :meth:`fit` (exploration never collapses to 0).
    shrinkage:
        Prior strength ``k`` of :meth:`fit`, in pseudo-samples: the refit covariance is
        ``(nu * S_ml + k * S_old) / (nu + k)`` with ``nu`` the effective residual degrees of
        freedom (``ESS - 1`` without contexts, so ``nu = 0`` at ESS 1). ``None`` means
        ``n_params + 1`` (the fewest samples that determine a full covariance). ``0`` disables
        shrinkage.
    ridge:
        Ridge strength on the gain in :meth:`fit`, relative to the unweighted feature variance
        of the batch; it pulls the gain towards the previous gain, so directions the weighted
        data cannot identify keep their old value. Does not touch the intercept.
    cov_rel_floor:
        Relative floor of :meth:`fit`: the new covariance is at least ``cov_rel_floor`` times the
        old one in every direction (Loewner order), capping the per-update contraction.
    """

    kind = KIND_LINEAR_GAUSSIAN

    def __init__(
        self,
        mean: Any,
        cov: Any,
        gain: Any | None = None,
        *,
        cov_floor: float = 1e-10,
        shrinkage: float | None = None,
        ridge: float = 1e-4,
        cov_rel_floor: float = 1e-3,
    ) -> None:
        bias = as_float_array(mean, "mean", 1)
        p = bias.shape[0]
        if p < 1:
            raise ValueError("mean: n_params must be >= 1")
        cov_arr, chol = as_spd_matrix(cov, "cov", p)
        if gain is None:
            gain_arr = np.zeros((p, 0))
        else:
            gain_arr = as_float_array(gain, "gain", 2, (p, None))
        self.n_params: int = p
        self.n_features: int = int(gain_arr.shape[1])
        self.bias = frozen(bias)
        self.cov = frozen(cov_arr)
        self.gain = frozen(gain_arr)
        self._chol = frozen(chol)
        self.cov_floor = as_positive_float(cov_floor, "cov_floor")
        self.shrinkage = (
            float(p + 1) if shrinkage is None else as_positive_float(shrinkage, "shrinkage", True)
        )
        self.ridge = as_positive_float(ridge, "ridge", allow_zero=True)
        self.cov_rel_floor = as_positive_float(cov_rel_floor, "cov_rel_floor", allow_zero=True)
        if self.cov_rel_floor >= 1.0:
            raise ValueError(f"cov_rel_floor: must be < 1, got {self.cov_rel_floor}")

    def __repr__(self) -> str:
        return f"LinearGaussianPolicy(n_params={self.n_params}, n_features={self.n_features})"

    # ------------------------------------------------------------------ evaluation

    def _means(self, ctx: np.ndarray) -> np.ndarray:
        return self.bias + ctx @ self.gain.T

    def mean(self, contexts: np.ndarray | None = None) -> np.ndarray:
        """Mean parameters: ``(n_params,)`` for no/one context, ``(n, n_params)`` for ``(n, d)``."""
        if contexts is None:
            if self.n_features > 0:
                raise ValueError(f"contexts: required, the policy has {self.n_features} features")
            return np.array(self.bias)
        arr = np.asarray(contexts, dtype=np.float64)
        if arr.ndim == 1:
            return self._means(as_contexts(arr[None, :], self.n_features))[0]
        return self._means(as_contexts(arr, self.n_features))

    def sample(
        self, rng: np.random.Generator, n: int | None = None, contexts: np.ndarray | None = None
    ) -> np.ndarray:
        """``(n, n_params)`` draws; one per row of ``contexts`` if given (``n`` defaults to 1)."""
        check_rng(rng)
        ctx = resolve_sample_count(n, contexts, self.n_features)
        z = rng.standard_normal((ctx.shape[0], self.n_params))
        return self._means(ctx) + z @ self._chol.T

    def log_density(self, omegas: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
        """``(n,)`` log N(omega_i; mean(phi_i), cov), via the Cholesky factor (no inverse)."""
        om = as_float_array(omegas, "omegas", 2, (None, self.n_params))
        ctx = as_contexts(contexts, self.n_features, om.shape[0])
        diff = om - self._means(ctx)
        white = scipy.linalg.solve_triangular(self._chol, diff.T, lower=True)
        maha = np.sum(white * white, axis=0)
        return -0.5 * (maha + self.n_params * _LOG_2PI) - self._half_logdet()

    def _half_logdet(self) -> float:
        return float(np.sum(np.log(np.diag(self._chol))))

    def entropy(self) -> float:
        """Differential entropy [nats]; context independent (the covariance is shared)."""
        return 0.5 * self.n_params * (1.0 + _LOG_2PI) + self._half_logdet()

    def kl_divergence(
        self, other: LinearGaussianPolicy, contexts: np.ndarray | None = None
    ) -> float:
        """``KL(self || other)``; for contextual policies the mean over the given contexts.

        Used to report the KL an update actually achieved against the CREPS bound epsilon.
        """
        if not isinstance(other, LinearGaussianPolicy):
            raise TypeError("other: expected a LinearGaussianPolicy")
        if (other.n_params, other.n_features) != (self.n_params, self.n_features):
            raise ValueError("other: n_params/n_features differ")
        if self.n_features > 0:
            ctx = as_contexts(contexts, self.n_features)
            if ctx.shape[0] == 0:
                raise ValueError("contexts: need at least one context row")
        else:
            ctx = np.zeros((1, 0)) if contexts is None else as_contexts(contexts, 0)
        l2 = other._chol
        a = scipy.linalg.solve_triangular(l2, self._chol, lower=True)
        trace_term = float(np.sum(a * a))
        diff = other._means(ctx) - self._means(ctx)
        white = scipy.linalg.solve_triangular(l2, diff.T, lower=True)
        maha = float(np.mean(np.sum(white * white, axis=0))) if ctx.shape[0] else 0.0
        logdet = 2.0 * (other._half_logdet() - self._half_logdet())
        return 0.5 * (trace_term + maha - self.n_params + logdet)

    def interpolate(self, other: LinearGaussianPolicy, t: float) -> Self:
        """The policy a fraction ``t`` of the way from ``self`` (t = 0) to ``other`` (t = 1).

        Mean, gain and covariance are interpolated linearly (a convex combination of
        positive definite matrices is positive definite); the settings are ``other``'s.
        KL(result || self) is 0 at t = 0 and grows continuously with t, which is what an
        update uses to keep the refitted policy within its trust region.
        """
        if not isinstance(other, LinearGaussianPolicy):
            raise TypeError("other: expected a LinearGaussianPolicy")
        if (other.n_params, other.n_features) != (self.n_params, self.n_features):
            raise ValueError("other: n_params/n_features differ")
        if not 0.0 <= t <= 1.0:
            raise ValueError(f"t must be in [0, 1], got {t}")
        return type(self)(
            (1.0 - t) * self.bias + t * other.bias,
            (1.0 - t) * self.cov + t * other.cov,
            (1.0 - t) * self.gain + t * other.gain if self.n_features > 0 else None,
            cov_floor=other.cov_floor,
            shrinkage=other.shrinkage,
            ridge=other.ridge,
            cov_rel_floor=other.cov_rel_floor,
        )

    # ------------------------------------------------------------------ update

    def fit(
        self, omegas: np.ndarray, weights: np.ndarray, contexts: np.ndarray | None = None
    ) -> Self:
        """Weighted maximum-likelihood refit to CREPS-weighted samples; returns a new policy.

        ``weights`` are the sample weights ``p_i`` (normalised here if they do not sum to one).
        """
        om = as_float_array(omegas, "omegas", 2, (None, self.n_params))
        n = om.shape[0]
        if n == 0:
            raise ValueError("omegas: need at least one sample")
        w = normalise_weights(weights, n)
        phi = as_contexts(contexts, self.n_features, n)
        ess = effective_sample_size(w)
        omega_bar = w @ om
        if self.n_features > 0:
            gain, bias, leverage = self._fit_gain(om, w, phi, omega_bar)
        else:
            gain, bias, leverage = np.array(self.gain), omega_bar, w
        # Residuals around the NEW mean (bias + gain @ phi).
        resid = om - bias - phi @ gain.T
        s_ml = (resid * w[:, None]).T @ resid
        # sum_i p_i^2 x_i' M^-1 x_i: for d = 0 this is sum p_i^2, the textbook weighted
        # correction; with contexts it also accounts for the d fitted gain columns.
        denom = 1.0 - float(np.sum(w * leverage))
        if denom > 1e-12:
            s_unbiased = s_ml / denom
            dof = ess * denom  # effective residual degrees of freedom (N - d - 1 if uniform)
        else:  # all weight effectively on <= d + 1 points: nothing to learn about spread
            s_unbiased = s_ml
            dof = 0.0
        k = self.shrinkage
        if dof + k > 0.0:
            cov = (dof * s_unbiased + k * self.cov) / (dof + k)
        else:
            cov = s_unbiased
        cov = floor_eigenvalues(cov, self.cov_floor, ref=self.cov, rel_floor=self.cov_rel_floor)
        return type(self)(
            bias,
            cov,
            gain if self.n_features > 0 else None,
            cov_floor=self.cov_floor,
            shrinkage=self.shrinkage,
            ridge=self.ridge,
            cov_rel_floor=self.cov_rel_floor,
        )

    def fit_relative(
        self,
        omegas: np.ndarray,
        weights: np.ndarray,
        base_weights: np.ndarray | None = None,
        contexts: np.ndarray | None = None,
    ) -> Self:
        """The refit measured relative to this policy: ``self + fit(p) - fit(q)``.

        ``fit(p)`` is :meth:`fit` with the CREPS weights, ``fit(q)`` the same refit with the
        sampling weights ``base_weights`` (uniform if None). Mean and gain move by the
        difference of the two fits; the covariance by their ratio in this policy's whitened
        frame, ``C_new = L expm(logm(L^-1 C_p L^-T) - logm(L^-1 C_q L^-T)) L^T`` (positive
        definite by construction). The refit's own sampling error is common to both fits
        and cancels, so uniform weights (p = q) return this policy unchanged, and the
        expected step is that of :meth:`fit` (``E fit(q)`` is this policy).
        """
        om = as_float_array(omegas, "omegas", 2, (None, self.n_params))
        n = om.shape[0]
        q = np.full(n, 1.0 / max(n, 1)) if base_weights is None else base_weights
        new, base = self.fit(om, weights, contexts), self.fit(om, q, contexts)
        l_old = self._chol

        def whitened_log(cov: np.ndarray) -> np.ndarray:
            white = scipy.linalg.solve_triangular(l_old, cov, lower=True)
            white = scipy.linalg.solve_triangular(l_old, white.T, lower=True)
            vals, vecs = np.linalg.eigh(0.5 * (white + white.T))
            return (vecs * np.log(vals)) @ vecs.T

        vals, vecs = np.linalg.eigh(whitened_log(new.cov) - whitened_log(base.cov))
        cov = l_old @ ((vecs * np.exp(vals)) @ vecs.T) @ l_old.T
        cov = floor_eigenvalues(cov, self.cov_floor, ref=self.cov, rel_floor=self.cov_rel_floor)
        return type(self)(
            self.bias + (new.bias - base.bias),
            cov,
            self.gain + (new.gain - base.gain) if self.n_features > 0 else None,
            cov_floor=self.cov_floor,
            shrinkage=self.shrinkage,
            ridge=self.ridge,
            cov_rel_floor=self.cov_rel_floor,
        )

    def _fit_gain(
        self, om: np.ndarray, w: np.ndarray, phi: np.ndarray, omega_bar: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Weighted ridge regression of omega on [1, phi]; returns gain, bias, leverages.

        Features are centred at their weighted mean (so the intercept decouples) and scaled by
        their unweighted batch std; the ridge penalises ``gain - old_gain`` in those units. Solved
        by lstsq on the sqrt(w)-scaled, ridge-augmented design (no normal equations).
        """
        d = self.n_features
        phi_bar = w @ phi
        phi_c = phi - phi_bar
        scale = np.std(phi, axis=0)
        scale = np.where(scale > 0.0, scale, 1.0)
        sw = np.sqrt(w)[:, None]
        z = sw * (phi_c / scale)
        target = sw * (om - omega_bar - phi_c @ self.gain.T)
        if self.ridge > 0.0:
            z_aug = np.vstack([z, math.sqrt(self.ridge) * np.eye(d)])
            t_aug = np.vstack([target, np.zeros((d, self.n_params))])
        else:
            z_aug, t_aug = z, target
        coef, *_ = np.linalg.lstsq(z_aug, t_aug, rcond=None)
        gain = self.gain + (coef / scale[:, None]).T
        bias = omega_bar - gain @ phi_bar
        # Diagonal of the hat matrix of the scaled design [sqrt(w), z] (intercept column is
        # orthogonal to z by the weighted centring), divided by sqrt(w_i)^2 -> w_i + lev_i.
        gram = z.T @ z + self.ridge * np.eye(d)
        lev = np.einsum("ij,jk,ik->i", z, np.linalg.pinv(gram, hermitian=True), z)
        return gain, bias, w + lev

    # ------------------------------------------------------------------ persistence

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (format header + fields); floats round-trip exactly."""
        out = policy_io.header(self.kind)
        out.update(
            n_params=self.n_params,
            n_features=self.n_features,
            mean=self.bias.tolist(),
            cov=self.cov.tolist(),
            gain=self.gain.tolist(),
            cov_floor=self.cov_floor,
            shrinkage=self.shrinkage,
            ridge=self.ridge,
            cov_rel_floor=self.cov_rel_floor,
        )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; raises :class:`PolicyFormatError` naming the bad field."""
        policy_io.check_header(data, cls.kind)

        def factory() -> Self:
            p = as_int(require(data, "n_params"), "n_params", 1)
            d = as_int(require(data, "n_features"), "n_features", 0)
            mean = as_float_array(require(data, "mean"), "mean", 1, (p,))
            cov = as_float_array(require(data, "cov"), "cov", 2, (p, p))
            gain_raw = require(data, "gain")
            if gain_raw is None and d == 0:
                gain = None
            else:
                gain = as_float_array(gain_raw, "gain", 2, (p, d))
                if d == 0:
                    gain = None
            return cls(
                mean,
                cov,
                gain,
                cov_floor=require(data, "cov_floor"),
                shrinkage=require(data, "shrinkage"),
                ridge=require(data, "ridge"),
                cov_rel_floor=require(data, "cov_rel_floor"),
            )

        return policy_io.build(cls.kind, factory)
