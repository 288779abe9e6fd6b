"""Upper-level policy interface and the validation helpers both representations share.

An upper-level policy ``q(omega | phi(s))`` proposes lower-level parameters ``omega`` for a
context feature vector ``phi(s)`` of dimension ``d`` (``d = 0``: no context). CREPS samples it,
reweights the samples (``p_i``) and calls :meth:`UpperLevelPolicy.fit` to get the next policy.

Validation raises :class:`ValueError` with a message that names the offending field, so a bad
argument (or a bad policy file, see :mod:`creps_ros.core.policy_io`) is diagnosable at once.
"""

from __future__ import annotations

from os import PathLike
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np
import scipy.linalg

#: Relative asymmetry tolerated in a covariance before it is rejected (then symmetrised).
SYMMETRY_RTOL = 1e-8


@runtime_checkable
class UpperLevelPolicy(Protocol):
    """What the CREPS loop needs from an upper-level policy (Gaussian or particle based)."""

    n_params: int
    n_features: int

    def sample(
        self, rng: np.random.Generator, n: int | None = None, contexts: np.ndarray | None = None
    ) -> np.ndarray:
        """``(n, n_params)`` samples; with ``contexts`` ``(n, d)`` one sample per row."""
        ...

    def log_density(self, omegas: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
        """``(n,)`` log q(omega_i | phi_i), needed for importance weights and diagnostics."""
        ...

    def mean(self, contexts: np.ndarray | None = None) -> np.ndarray:
        """``(n_params,)`` or ``(n, n_params)``: what a deterministic deployment would run."""
        ...

    def fit(
        self, omegas: np.ndarray, weights: np.ndarray, contexts: np.ndarray | None = None
    ) -> Self:
        """A new policy fitted to weighted samples; ``self`` is left unchanged."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict including the format header."""
        ...

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; raises ``PolicyFormatError`` on malformed input."""
        ...

    def save(self, path: str | PathLike[str]) -> None:
        """Atomically write the policy as JSON."""
        ...

    @classmethod
    def load(cls, path: str | PathLike[str]) -> Self:
        """Read a policy written by :meth:`save`."""
        ...


def as_float_array(
    value: Any, name: str, ndim: int, shape: tuple[int | None, ...] | None = None
) -> np.ndarray:
    """Convert ``value`` to a finite float64 array of the given rank/shape (``None`` = any).

    Centralised so every field error says which field is wrong instead of surfacing as a
    numpy broadcasting error deep inside sampling.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-d array, got shape {arr.shape}")
    if shape is not None:
        for axis, (got, want) in enumerate(zip(arr.shape, shape, strict=True)):
            if want is not None and got != want:
                raise ValueError(
                    f"{name}: expected shape {_fmt_shape(shape)}, got {arr.shape} (axis {axis})"
                )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values (NaN or inf)")
    return arr


def _fmt_shape(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def as_spd_matrix(value: Any, name: str, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate a symmetric positive-definite ``(dim, dim)`` matrix.

    Returns the exactly symmetrised matrix and its lower Cholesky factor. Symmetrising is
    idempotent for already symmetric input, so a save/load round trip is bit-exact.
    """
    mat = as_float_array(value, name, 2, (dim, dim))
    scale = float(np.max(np.abs(mat))) if mat.size else 0.0
    if mat.size and np.max(np.abs(mat - mat.T)) > SYMMETRY_RTOL * max(scale, 1e-300):
        raise ValueError(f"{name}: matrix is not symmetric")
    mat = 0.5 * (mat + mat.T)
    try:
        chol = scipy.linalg.cholesky(mat, lower=True)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: matrix is not positive definite") from None
    if not np.all(np.isfinite(chol)) or np.any(np.diag(chol) <= 0.0):
        raise ValueError(f"{name}: matrix is not positive definite")
    return mat, chol


def as_positive_float(value: Any, name: str, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0); hyperparameters outside that range are always bugs."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    out = float(value)
    if not np.isfinite(out) or out < 0.0 or (out == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: must be finite and {bound}, got {out!r}")
    return out


def as_int(value: Any, name: str, minimum: int = 0) -> int:
    """An integer >= ``minimum`` (bools and floats with a fractional part are rejected)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer | float):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    out = int(value)
    if out < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {out}")
    return out


def normalise_weights(weights: Any, n: int, name: str = "weights") -> np.ndarray:
    """Finite, non-negative ``(n,)`` weights scaled to sum to one.

    Already normalised input (sum within 1e-9 of one) is returned unchanged, which keeps
    serialisation round trips bit-exact.
    """
    w = as_float_array(weights, name, 1, (n,))
    if np.any(w < 0.0):
        raise ValueError(f"{name}: contains negative values")
    total = float(np.sum(w))
    if not total > 0.0:
        raise ValueError(f"{name}: must have a positive sum")
    if abs(total - 1.0) > 1e-9:
        w = w / total
    return w


def effective_sample_size(weights: np.ndarray) -> float:
    """Kish ESS ``1 / sum p_i^2`` of normalised weights: 1 (one sample) .. n (uniform)."""
    return float(1.0 / np.sum(np.square(weights)))


def as_contexts(
    contexts: Any, n_features: int, n: int | None = None, name: str = "contexts"
) -> np.ndarray:
    """Contexts as an ``(n, d)`` array, checking ``d`` and (if given) ``n``.

    ``None`` is allowed only for ``d = 0`` and then needs ``n``.
    """
    if contexts is None:
        if n_features > 0:
            raise ValueError(f"{name}: required, the policy has {n_features} context features")
        if n is None:
            raise ValueError(f"{name}: either n or contexts must be given")
        return np.zeros((n, 0))
    arr = as_float_array(contexts, name, 2, (n, n_features))
    return arr


def resolve_sample_count(n: int | None, contexts: Any, n_features: int) -> np.ndarray:
    """Contexts ``(n, d)`` for :meth:`sample`: one sample per context row, ``n`` defaults to 1."""
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n: expected a non-negative integer, got {n!r}")
        n = int(n)
    if contexts is None and n is None:
        n = 1
    return as_contexts(contexts, n_features, n)


def floor_eigenvalues(
    cov: np.ndarray, abs_floor: float, ref: np.ndarray | None = None, rel_floor: float = 0.0
) -> np.ndarray:
    """Return a symmetric PD version of ``cov`` with floored eigenvalues.

    Two floors: relative to ``ref`` (eigenvalues of ``L_ref^-1 cov L_ref^-T`` at least
    ``rel_floor``, i.e. ``cov >= rel_floor * ref`` in Loewner order — an affine-invariant cap on
    how much any direction can contract in one update), then absolute: every eigenvalue at least
    ``max(abs_floor, 1e-12 * largest)`` so the result stays numerically Cholesky-factorisable.
    """
    cov = 0.5 * (cov + cov.T)
    if ref is not None and rel_floor > 0.0:
        lref = scipy.linalg.cholesky(ref, lower=True)
        white = scipy.linalg.solve_triangular(lref, cov, lower=True)
        white = scipy.linalg.solve_triangular(lref, white.T, lower=True)
        vals, vecs = np.linalg.eigh(0.5 * (white + white.T))
        white = (vecs * np.maximum(vals, rel_floor)) @ vecs.T
        cov = lref @ white @ lref.T
        cov = 0.5 * (cov + cov.T)
    vals, vecs = np.linalg.eigh(cov)
    floor = max(abs_floor, 1e-12 * float(max(vals.max(initial=0.0), 0.0)))
    cov = (vecs * np.maximum(vals, floor)) @ vecs.T
    return 0.5 * (cov + cov.T)


def check_rng(rng: Any) -> np.random.Generator:
    """Only an explicit Generator: reproducibility must never depend on global numpy state."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    return rng


def frozen(arr: np.ndarray) -> np.ndarray:
    """Read-only float64 copy: policies are immutable values (``fit`` returns a new one)."""
    out = np.array(arr, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out
