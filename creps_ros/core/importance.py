"""Non-parametric upper-level policy: weighted particles with a Gaussian kernel (paper II-C).

CREPS gives every evaluated sample a weight ``p_i``; instead of projecting those weights onto a
Gaussian (which averages two good but separated modes into a bad middle), this policy keeps the
weighted samples themselves. Sampling picks a particle with probability ``p_i`` and perturbs it
with ``N(0, H)``. With context features ``phi``, the particle choice is conditioned on the
context by a Nadaraya-Watson kernel: ``P(i | phi) ∝ p_i K_ctx(phi - phi_i)``.
"""

from __future__ import annotations

import math
from typing import Any, Self

import numpy as np
import scipy.linalg
from scipy.special import logsumexp

from creps_ros.core import policy_io
from creps_ros.core.policy_io import KIND_IMPORTANCE_SAMPLING, require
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

__all__ = ["ImportanceSamplingPolicy", "silverman_factor"]

_LOG_2PI = math.log(2.0 * math.pi)
#: Upper bound on elements of the temporary (rows, particles, dim) arrays in pairwise kernels.
_CHUNK_ELEMENTS = 4_000_000


def silverman_factor(n_eff: float, dim: int) -> float:
    """Silverman's rule-of-thumb bandwidth factor ``h`` (kernel std = h * data std).

    ``h = (4 / (dim + 2)) ** (1 / (dim + 4)) * n_eff ** (-1 / (dim + 4))``; the ESS replaces
    the sample count because weighted samples carry less information than unweighted ones.
    """
    return (4.0 / (dim + 2.0)) ** (1.0 / (dim + 4.0)) * max(n_eff, 1.0) ** (-1.0 / (dim + 4.0))


def _pairwise_half_maha(x: np.ndarray, centres: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """``(n, m)`` matrix of ``0.5 * (x_i - c_j)' (L L')^-1 (x_i - c_j)``, chunked over rows."""
    xw = scipy.linalg.solve_triangular(chol, x.T, lower=True).T
    cw = scipy.linalg.solve_triangular(chol, centres.T, lower=True).T
    n, m, k = xw.shape[0], cw.shape[0], cw.shape[1]
    out = np.empty((n, m))
    step = max(1, _CHUNK_ELEMENTS // max(1, m * k))
    for start in range(0, n, step):
        diff = xw[start : start + step, None, :] - cw[None, :, :]
        out[start : start + step] = 0.5 * np.einsum("ijk,ijk->ij", diff, diff)
    return out


def _weighted_cov(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Bias-corrected weighted covariance (``1 / (1 - sum w^2)`` when ESS > 1)."""
    centred = x - w @ x
    cov = (centred * w[:, None]).T @ centred
    denom = 1.0 - float(np.sum(w * w))
    return cov / denom if denom > 1e-12 else cov


class ImportanceSamplingPolicy(policy_io.PolicyFile):
    """Weighted particle set ``{omega_i, p_i (, phi_i)}`` with Gaussian kernels.

    Parameters
    ----------
    particles:
        ``(m, n_params)`` particle locations ``omega_i``.
    weights:
        ``(m,)`` non-negative particle probabilities (normalised here).
    bandwidth:
        ``(n_params, n_params)`` SPD kernel covariance ``H``.
    contexts:
        ``(m, d)`` context features of the particles, ``None`` for ``d = 0``.
    context_bandwidth:
        ``(d, d)`` SPD context-kernel covariance; required iff ``d > 0``.
    max_particles:
        :meth:`fit` keeps at most this many (the heaviest) particles; also enforced here.
    bandwidth_scale:
        Multiplies the Silverman factor (kernel std) in :meth:`fit`; < 1 sharpens multimodal fits
        (the rule of thumb assumes one Gaussian mode and oversmooths several).
    bandwidth_floor:
        Absolute eigenvalue floor of both bandwidths in :meth:`fit`.
    bandwidth_rel_floor:
        In :meth:`fit` the new bandwidths are at least this fraction of the old ones in every
        direction, so a degenerate update (ESS ~ 1) cannot collapse exploration at once
        (default 0.01: the kernel std shrinks at most 10x per update).
    prune_ratio:
        :meth:`fit` drops samples whose weight is below ``prune_ratio * max weight``.
    """

    kind = KIND_IMPORTANCE_SAMPLING

    def __init__(
        self,
        particles: Any,
        weights: Any,
        bandwidth: Any,
        contexts: Any | None = None,
        context_bandwidth: Any | None = None,
        *,
        max_particles: int = 2000,
        bandwidth_scale: float = 1.0,
        bandwidth_floor: float = 1e-10,
        bandwidth_rel_floor: float = 0.01,
        prune_ratio: float = 1e-10,
    ) -> None:
        parts = as_float_array(particles, "particles", 2)
        m, p = parts.shape
        if m < 1:
            raise ValueError("particles: need at least one particle")
        if p < 1:
            raise ValueError("particles: n_params must be >= 1")
        self.max_particles = as_int(max_particles, "max_particles", 1)
        if m > self.max_particles:
            raise ValueError(f"particles: {m} particles exceed max_particles={self.max_particles}")
        w = normalise_weights(weights, m)
        h, h_chol = as_spd_matrix(bandwidth, "bandwidth", p)
        if contexts is None:
            ctx = np.zeros((m, 0))
        else:
            ctx = as_float_array(contexts, "contexts", 2, (m, None))
        d = ctx.shape[1]
        if d > 0:
            if context_bandwidth is None:
                raise ValueError("context_bandwidth: required when contexts are given")
            hc, hc_chol = as_spd_matrix(context_bandwidth, "context_bandwidth", d)
        else:
            if context_bandwidth is not None and np.size(context_bandwidth) > 0:
                raise ValueError("context_bandwidth: given but the policy has no contexts")
            hc, hc_chol = np.zeros((0, 0)), np.zeros((0, 0))
        self.n_params: int = p
        self.n_features: int = d
        self.particles = frozen(parts)
        self.weights = frozen(w)
        self.bandwidth = frozen(h)
        self.contexts = frozen(ctx)
        self.context_bandwidth = frozen(hc)
        self._chol = frozen(h_chol)
        self._ctx_chol = frozen(hc_chol)
        with np.errstate(divide="ignore"):
            self._log_w = frozen(np.log(w))
        self.bandwidth_scale = as_positive_float(bandwidth_scale, "bandwidth_scale")
        self.bandwidth_floor = as_positive_float(bandwidth_floor, "bandwidth_floor")
        self.bandwidth_rel_floor = as_positive_float(
            bandwidth_rel_floor, "bandwidth_rel_floor", allow_zero=True
        )
        if self.bandwidth_rel_floor >= 1.0:
            raise ValueError(f"bandwidth_rel_floor: must be < 1, got {self.bandwidth_rel_floor}")
        self.prune_ratio = as_positive_float(prune_ratio, "prune_ratio", allow_zero=True)
        if self.prune_ratio >= 1.0:
            raise ValueError(f"prune_ratio: must be < 1, got {self.prune_ratio}")

    @classmethod
    def from_gaussian(
        cls, mean: Any, cov: Any, context_bandwidth: Any | None = None, **kwargs: Any
    ) -> Self:
        """A one-particle policy equal to ``N(mean, cov)`` for every context: a natural start.

        With ``context_bandwidth`` ``(d, d)`` the particle sits at context 0 (irrelevant while
        it is the only particle).
        """
        mean_arr = as_float_array(mean, "mean", 1)
        contexts = None
        if context_bandwidth is not None:
            d = np.shape(context_bandwidth)[0]
            contexts = np.zeros((1, d))
        return cls(mean_arr[None, :], [1.0], cov, contexts, context_bandwidth, **kwargs)

    def __repr__(self) -> str:
        return (
            f"ImportanceSamplingPolicy(n_params={self.n_params}, n_features={self.n_features}, "
            f"n_particles={self.n_particles}, ess={self.effective_sample_size:.1f})"
        )

    @property
    def n_particles(self) -> int:
        """Number of particles."""
        return int(self.particles.shape[0])

    @property
    def effective_sample_size(self) -> float:
        """Kish ESS of the particle weights (how many particles effectively matter)."""
        return effective_sample_size(self.weights)

    # ------------------------------------------------------------------ evaluation

    def _log_particle_probs(self, ctx: np.ndarray) -> np.ndarray:
        """``(n, m)`` normalised log P(i | phi_n); rows identical to log p when d = 0.

        Normalised in log space, so a context far from every particle still gets a proper
        distribution (dominated by the nearest particles) instead of 0/0.
        """
        n = ctx.shape[0]
        if self.n_features == 0:
            return np.broadcast_to(self._log_w, (n, self.n_particles))
        log_a = self._log_w[None, :] - _pairwise_half_maha(ctx, self.contexts, self._ctx_chol)
        return log_a - logsumexp(log_a, axis=1, keepdims=True)

    def mean(self, contexts: np.ndarray | None = None) -> np.ndarray:
        """Mixture mean: ``(n_params,)`` for no/one context, ``(n, n_params)`` for ``(n, d)``."""
        if contexts is None:
            if self.n_features > 0:
                raise ValueError(f"contexts: required, the policy has {self.n_features} features")
            return self.weights @ self.particles
        arr = np.asarray(contexts, dtype=np.float64)
        single = arr.ndim == 1
        ctx = as_contexts(arr[None, :] if single else arr, self.n_features)
        out = np.exp(self._log_particle_probs(ctx)) @ self.particles
        return out[0] if single else out

    def sample(
        self, rng: np.random.Generator, n: int | None = None, contexts: np.ndarray | None = None
    ) -> np.ndarray:
        """``(n, n_params)`` draws: particle index by (conditional) weight, plus ``N(0, H)``."""
        check_rng(rng)
        ctx = resolve_sample_count(n, contexts, self.n_features)
        k = ctx.shape[0]
        u = rng.random(k)
        m = self.n_particles
        if self.n_features == 0:
            cdf = np.cumsum(self.weights)
            idx = np.searchsorted(cdf / cdf[-1], u, side="right")
        else:
            cdf = np.cumsum(np.exp(self._log_particle_probs(ctx)), axis=1)
            idx = np.sum(cdf / cdf[:, -1:] <= u[:, None], axis=1)
        idx = np.minimum(idx, m - 1)
        z = rng.standard_normal((k, self.n_params))
        return self.particles[idx] + z @ self._chol.T

    def log_density(self, omegas: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
        """``(n,)`` log sum_i P(i | phi) N(omega; omega_i, H), by log-sum-exp (no underflow)."""
        om = as_float_array(omegas, "omegas", 2, (None, self.n_params))
        ctx = as_contexts(contexts, self.n_features, om.shape[0])
        log_kernel = -_pairwise_half_maha(om, self.particles, self._chol)
        log_norm = 0.5 * self.n_params * _LOG_2PI + float(np.sum(np.log(np.diag(self._chol))))
        return logsumexp(self._log_particle_probs(ctx) + log_kernel, axis=1) - log_norm

    # ------------------------------------------------------------------ update

    def fit(
        self, omegas: np.ndarray, weights: np.ndarray, contexts: np.ndarray | None = None
    ) -> Self:
        """New particle set from CREPS-weighted samples; ``self`` only supplies settings/floors.

        Keeps samples with weight >= ``prune_ratio * max``, at most ``max_particles`` of the
        heaviest (ties: earlier sample first), renormalised. Bandwidths: Silverman on the weighted
        covariance with the ESS as sample count, times ``bandwidth_scale``, then floored.
        """
        om = as_float_array(omegas, "omegas", 2, (None, self.n_params))
        n = om.shape[0]
        if n == 0:
            raise ValueError("omegas: need at least one sample")
        w = normalise_weights(weights, n)
        phi = as_contexts(contexts, self.n_features, n)
        keep = np.flatnonzero(w >= self.prune_ratio * w.max())
        if keep.size > self.max_particles:
            heaviest = np.argsort(-w[keep], kind="stable")[: self.max_particles]
            keep = np.sort(keep[heaviest])
        w_new = w[keep] / np.sum(w[keep])
        ess = effective_sample_size(w_new)
        om_new, phi_new = om[keep], phi[keep]
        h = self._bandwidth_rule(om_new, w_new, ess, self.bandwidth)
        ctx_args: tuple[Any, Any] = (None, None)
        if self.n_features > 0:
            ctx_args = (phi_new, self._bandwidth_rule(phi_new, w_new, ess, self.context_bandwidth))
        return type(self)(
            om_new,
            w_new,
            h,
            *ctx_args,
            max_particles=self.max_particles,
            bandwidth_scale=self.bandwidth_scale,
            bandwidth_floor=self.bandwidth_floor,
            bandwidth_rel_floor=self.bandwidth_rel_floor,
            prune_ratio=self.prune_ratio,
        )

    def _bandwidth_rule(
        self, x: np.ndarray, w: np.ndarray, ess: float, old: np.ndarray
    ) -> np.ndarray:
        h = (self.bandwidth_scale * silverman_factor(ess, x.shape[1])) ** 2
        raw = h * _weighted_cov(x, w)
        return floor_eigenvalues(
            raw, self.bandwidth_floor, ref=old, rel_floor=self.bandwidth_rel_floor
        )

    # ------------------------------------------------------------------ persistence

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (format header + fields); floats round-trip exactly."""
        out = policy_io.header(self.kind)
        has_ctx = self.n_features > 0
        out.update(
            n_params=self.n_params,
            n_features=self.n_features,
            n_particles=self.n_particles,
            particles=self.particles.tolist(),
            weights=self.weights.tolist(),
            bandwidth=self.bandwidth.tolist(),
            contexts=self.contexts.tolist() if has_ctx else None,
            context_bandwidth=self.context_bandwidth.tolist() if has_ctx else None,
            max_particles=self.max_particles,
            bandwidth_scale=self.bandwidth_scale,
            bandwidth_floor=self.bandwidth_floor,
            bandwidth_rel_floor=self.bandwidth_rel_floor,
            prune_ratio=self.prune_ratio,
        )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; raises :class:`PolicyFormatError` naming the bad field."""
        policy_io.check_header(data, cls.kind)

        def factory() -> Self:
            p = as_int(require(data, "n_params"), "n_params", 1)
            d = as_int(require(data, "n_features"), "n_features", 0)
            m = as_int(require(data, "n_particles"), "n_particles", 1)
            particles = as_float_array(require(data, "particles"), "particles", 2, (m, p))
            weights = as_float_array(require(data, "weights"), "weights", 1, (m,))
            bandwidth = as_float_array(require(data, "bandwidth"), "bandwidth", 2, (p, p))
            contexts = context_bw = None
            if d > 0:
                contexts = as_float_array(require(data, "contexts"), "contexts", 2, (m, d))
                context_bw = as_float_array(
                    require(data, "context_bandwidth"), "context_bandwidth", 2, (d, d)
                )
            else:
                for name in ("contexts", "context_bandwidth"):
                    if require(data, name) is not None:
                        raise ValueError(f"{name}: must be null when n_features is 0")
            return cls(
                particles,
                weights,
                bandwidth,
                contexts,
                context_bw,
                max_particles=require(data, "max_particles"),
                bandwidth_scale=require(data, "bandwidth_scale"),
                bandwidth_floor=require(data, "bandwidth_floor"),
                bandwidth_rel_floor=require(data, "bandwidth_rel_floor"),
                prune_ratio=require(data, "prune_ratio"),
            )

        return policy_io.build(cls.kind, factory)
