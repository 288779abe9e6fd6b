"""Algorithm 1 (Constrained REPS) as an ask/tell optimiser and a loop around it.

The ask/tell split (as in pycma) lets the caller do the evaluating: a simulator
batch, a process pool, or a learner node waiting for a real robot episode. Each
asked candidate carries an id, so results may come back in any order and an
aborted episode can simply be asked again.

One iteration::

    candidates = search.ask()                      # omega ~ pi(omega | s), s ~ mu(s)
    for c in candidates:
        search.tell(c.id, reward, constraint_vector)
    record = search.update()                       # CREPS weights, refit pi

``run`` drives K such iterations with a batch rollout function and a progress
callback; ``update`` works on whatever has been told, so a learner can also update
from a handful of real episodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from creps_ros.core.creps import CrepsResult, SolverOptions, solve

__all__ = [
    "Candidate",
    "ConstrainedREPS",
    "CrepsSettings",
    "IterationRecord",
    "eta_floor",
    "mean_shift",
    "refit",
    "reward_noise_of",
    "run",
]

def _identity_features(contexts: np.ndarray) -> np.ndarray:
    """The default features: the contexts themselves (a module function, so a search
    object pickles, e.g. to checkpoint a long run)."""
    return np.asarray(contexts, dtype=float)


#: (omegas (n, p), contexts (n, c) or None) -> (rewards (n,), constraints (n, m))
BatchRollout = Callable[[np.ndarray, "np.ndarray | None"], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class CrepsSettings:
    """Fixed settings of a CREPS run (the changing state lives in ConstrainedREPS)."""

    epsilon: float = 0.5
    min_expected: tuple[float, ...] = (0.8,)
    n_samples: int = 150
    #: previous batches re-used with importance weights pi_now / pi_then (0 = none)
    reuse_batches: int = 0
    solver: SolverOptions = field(default_factory=SolverOptions)
    #: the KL bound holds for the sample weights; the refitted policy moves further
    #: (``python -m creps_ros.bench.policy_kl``: with 6 parameters, epsilon 0.5 and 10
    #: samples, median 1.1). True keeps KL(new || old) of the policy itself within
    #: epsilon, by interpolating the refit towards the old policy (policies with an
    #: ``interpolate`` method: the Gaussian)
    limit_policy_kl: bool = False
    #: refit relative to the current policy (``fit_relative``: the change the CREPS
    #: weights make against the sampling weights), so that weights carrying no
    #: information leave the policy as it is; False: the plain weighted refit
    relative_refit: bool = False
    #: standard deviation of an episode's reward around its expectation [reward units]
    #: when an update is given none (0: unknown, no noise floor for eta)
    reward_noise: float = 0.0
    #: the root-mean-square mean shift [old-policy standard deviations, Mahalanobis]
    #: that rewards of pure noise (``reward_noise``) may cause: it sets eta's noise
    #: floor, ``eta_floor = reward_noise * sqrt(n_params * sum q_i^2) / noise_shift``
    #: (docs/method.md, "Small noisy batches")
    noise_shift: float = 0.05

    def __post_init__(self) -> None:
        if not (np.isfinite(self.epsilon) and self.epsilon > 0):
            raise ValueError(f"epsilon must be > 0, got {self.epsilon}")
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        if self.reuse_batches < 0:
            raise ValueError(f"reuse_batches must be >= 0, got {self.reuse_batches}")
        if not all(np.isfinite(b) for b in self.min_expected):
            raise ValueError(f"min_expected must be finite, got {self.min_expected}")
        if not (np.isfinite(self.reward_noise) and self.reward_noise >= 0):
            raise ValueError(f"reward_noise must be >= 0, got {self.reward_noise}")
        if not (np.isfinite(self.noise_shift) and self.noise_shift > 0):
            raise ValueError(f"noise_shift must be > 0, got {self.noise_shift}")


@dataclass(frozen=True)
class Candidate:
    """One asked policy sample."""

    id: int
    iteration: int
    omega: np.ndarray
    context: np.ndarray | None
    features: np.ndarray | None
    #: log density of omega under the policy that sampled it (for re-use weights)
    log_density: float


@dataclass(frozen=True)
class IterationRecord:
    """What one update saw and did."""

    iteration: int
    n_samples: int
    #: plain means over the batch just evaluated (what a learning curve shows)
    mean_reward: float
    mean_constraints: np.ndarray
    #: the same quantities under the CREPS weights (what the update aimed for)
    result: CrepsResult
    elapsed_s: float
    #: KL(new policy || old policy): exact for the Gaussian, else estimated on the
    #: samples (self-normalised importance weights new / sampling density)
    policy_kl: float = float("nan")
    #: fraction of the refit applied (1 unless ``limit_policy_kl`` pulled it back)
    policy_step: float = 1.0
    #: the episode-reward noise the update used [reward units] (0: none) and the floor it
    #: set for eta; ``step_cut``: eta was held at that floor (status ``noise_floor``)
    reward_noise: float = 0.0
    eta_floor: float = 0.0
    #: how far the policy mean moved, in standard deviations of the old policy
    #: (Mahalanobis; nan for a policy without a covariance)
    mean_shift: float = float("nan")
    #: "relative" (``fit_relative``) or "plain"
    refit: str = "plain"

    @property
    def step_cut(self) -> bool:
        return self.result.status == "noise_floor"

    @property
    def feasible(self) -> bool:
        return self.result.feasible

    def as_dict(self) -> dict:
        r = self.result
        return {
            "iteration": self.iteration,
            "n_samples": self.n_samples,
            "mean_reward": self.mean_reward,
            "mean_constraints": self.mean_constraints.tolist(),
            "expected_reward": r.expected_reward,
            "expected_constraints": r.expected_constraints.tolist(),
            "kl": r.kl,
            "policy_kl": self.policy_kl,
            "policy_step": self.policy_step,
            "ess": r.effective_sample_size,
            "feasible": r.feasible,
            "status": r.status,
            "eta": r.eta,
            "solver_iterations": r.iterations,
            "elapsed_s": self.elapsed_s,
            "reward_noise": self.reward_noise,
            "eta_floor": self.eta_floor,
            "step_cut": self.step_cut,
            "mean_shift": self.mean_shift,
            "refit": self.refit,
        }


class ConstrainedREPS:
    """Ask/tell CREPS over an upper-level policy (Gaussian or importance sampling).

    Args:
        policy: upper-level policy with ``sample``, ``log_density`` and ``fit``.
        settings: fixed run settings.
        rng: the only source of randomness (policy samples and contexts).
        context_sampler: ``(rng, n) -> (n, c)`` contexts s ~ mu(s); None for no context.
        features: ``contexts (n, c) -> (n, d)`` feature map phi(s); identity by default.
    """

    def __init__(
        self,
        policy,
        settings: CrepsSettings,
        rng: np.random.Generator,
        context_sampler: Callable[[np.random.Generator, int], np.ndarray] | None = None,
        features: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.policy = policy
        self.settings = settings
        self.rng = rng
        self.context_sampler = context_sampler
        self.features = features or _identity_features
        self.iteration = 0
        self._next_id = 0
        self._pending: dict[int, Candidate] = {}
        self._batch: list[tuple[Candidate, float, np.ndarray]] = []
        self._history: list[list[tuple[Candidate, float, np.ndarray]]] = []

    # ------------------------------------------------------------------ ask / tell

    def ask(self, n: int | None = None, contexts: np.ndarray | None = None) -> list[Candidate]:
        """Sample ``n`` candidates (default ``settings.n_samples``) for this iteration."""
        if contexts is None and self.context_sampler is not None:
            contexts = np.asarray(self.context_sampler(self.rng, n or self.settings.n_samples))
        if contexts is not None:
            contexts = np.atleast_2d(np.asarray(contexts, dtype=float))
            n = contexts.shape[0]
            feats = np.atleast_2d(self.features(contexts))
        else:
            n = n or self.settings.n_samples
            feats = None
        omegas = self.policy.sample(self.rng, n=n, contexts=feats)
        logp = self.policy.log_density(omegas, contexts=feats)
        out = []
        for i in range(n):
            c = Candidate(
                id=self._next_id, iteration=self.iteration, omega=omegas[i].copy(),
                context=None if contexts is None else contexts[i].copy(),
                features=None if feats is None else feats[i].copy(),
                log_density=float(logp[i]))
            self._pending[c.id] = c
            self._next_id += 1
            out.append(c)
        return out

    def tell(self, candidate_id: int, reward: float, constraints: Sequence[float]) -> None:
        """Record the outcome of an asked candidate (any order; each id at most once)."""
        if candidate_id not in self._pending:
            raise KeyError(f"unknown or already told candidate id {candidate_id}")
        cons = np.atleast_1d(np.asarray(constraints, dtype=float))
        m = len(self.settings.min_expected)
        if cons.shape != (m,):
            raise ValueError(f"expected {m} constraint values, got shape {cons.shape}")
        if not (np.isfinite(reward) and np.all(np.isfinite(cons))):
            raise ValueError(f"reward and constraints must be finite, got {reward}, {cons}")
        self._batch.append((self._pending.pop(candidate_id), float(reward), cons))

    def add(self, omega: Sequence[float], reward: float, constraints: Sequence[float],
            context: Sequence[float] | None = None) -> Candidate:
        """Record the outcome of a sample drawn from the current policy outside :meth:`ask`
        (e.g. a real-robot candidate proposed and persisted one at a time): it enters the
        next update exactly as a told candidate, with its density under the current
        policy. Returns the candidate it became."""
        ctx = None if context is None else np.atleast_1d(np.asarray(context, dtype=float))
        feats = None if ctx is None else np.atleast_2d(self.features(ctx[None, :]))
        om = np.asarray(omega, dtype=float).reshape(1, -1)
        c = Candidate(id=self._next_id, iteration=self.iteration, omega=om[0].copy(),
                      context=ctx, features=None if feats is None else feats[0].copy(),
                      log_density=float(self.policy.log_density(om, contexts=feats)[0]))
        self._next_id += 1
        self._pending[c.id] = c
        try:
            self.tell(c.id, reward, constraints)
        except (KeyError, ValueError):
            self._pending.pop(c.id, None)
            raise
        return c

    @property
    def n_told(self) -> int:
        return len(self._batch)

    def forget_pending(self) -> None:
        """Drop asked-but-not-told candidates (e.g. episodes that were aborted)."""
        self._pending.clear()

    # ------------------------------------------------------------------ update

    def update(self, reward_noise: float | None = None) -> IterationRecord:
        """Run the CREPS update on the told results and refit the policy.

        ``reward_noise``: this batch's episode-reward noise [reward units] (e.g. estimated
        by :func:`reward_noise_of`); None takes ``settings.reward_noise``."""
        if not self._batch:
            raise RuntimeError("update() needs at least one told result")
        t0 = time.perf_counter()
        reuse = self.settings.reuse_batches
        batches = self._history[-reuse:] if reuse else []
        samples = [s for b in batches for s in b] + self._batch
        omegas = np.array([c.omega for c, _, _ in samples])
        rewards = np.array([r for _, r, _ in samples])
        cons = np.array([c for _, _, c in samples])
        feats = None
        if samples[0][0].features is not None:
            feats = np.array([c.features for c, _, _ in samples])
        base_weights = None
        log_then = np.array([c.log_density for c, _, _ in samples])
        if batches:
            # importance weights pi_now / pi_then, normalised in log space
            log_w = self.policy.log_density(omegas, contexts=feats) - log_then
            base_weights = np.exp(log_w - log_w.max())
        noise = self.settings.reward_noise if reward_noise is None else float(reward_noise)
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"reward_noise must be >= 0, got {reward_noise}")
        q = (np.full(len(samples), 1.0 / len(samples)) if base_weights is None
             else base_weights / base_weights.sum())
        floor = eta_floor(noise, self.policy.n_params, q, self.settings.noise_shift)
        result = solve(rewards, cons, epsilon=self.settings.epsilon,
                       min_expected=np.asarray(self.settings.min_expected), features=feats,
                       base_weights=base_weights, options=self.settings.solver,
                       eta_floor=floor)
        old = self.policy
        self.policy, policy_kl, step = refit(old, omegas, result.weights, feats,
                                             log_then, self.settings, base_weights=q)
        batch_r = np.array([r for _, r, _ in self._batch])
        batch_c = np.array([c for _, _, c in self._batch])
        record = IterationRecord(
            iteration=self.iteration, n_samples=len(self._batch),
            mean_reward=float(batch_r.mean()), mean_constraints=batch_c.mean(axis=0),
            result=result, elapsed_s=time.perf_counter() - t0, policy_kl=policy_kl,
            policy_step=step, reward_noise=noise, eta_floor=floor,
            mean_shift=mean_shift(old, self.policy, feats),
            refit="relative" if _refits_relative(old, self.settings) else "plain")
        self._history.append(self._batch)
        if len(self._history) > max(self.settings.reuse_batches, 1):
            self._history = self._history[-max(self.settings.reuse_batches, 1):]
        self._batch = []
        self._pending.clear()
        self.iteration += 1
        return record


def eta_floor(reward_noise: float, n_params: int, base_weights: np.ndarray,
              noise_shift: float) -> float:
    """Eta's noise floor [reward units]: rewards of pure noise then move the mean by
    ``noise_shift`` old-policy standard deviations (root mean square) at most.

    To first order in noise/eta, weights ``p ∝ q exp(R / eta)`` on rewards that are noise
    of standard deviation ``s`` are ``p_i = q_i (1 + n_i / eta)``; the relative refit moves
    the mean by ``sum (p_i - q_i) (omega_i - mu)``, whose mean square in old-policy
    standard deviations is ``n_params * sum q_i^2 * (s / eta)^2`` (docs/method.md).
    """
    if reward_noise <= 0:
        return 0.0
    return float(reward_noise * np.sqrt(n_params * np.sum(np.square(base_weights)))
                 / noise_shift)


def reward_noise_of(rewards: Sequence[float]) -> float | None:
    """An episode-reward noise figure from rewards of one outcome (e.g. the crossings of a
    batch): their sample standard deviation, None with fewer than 3. Every difference
    among them counts as noise: differences at that level are not followed."""
    r = np.asarray(rewards, dtype=float)
    return float(np.std(r, ddof=1)) if r.size >= 3 else None


def mean_shift(old, new, feats: np.ndarray | None = None) -> float:
    """How far the policy mean moved, in old-policy standard deviations (Mahalanobis; the
    root mean square over ``feats`` for a contextual policy); nan without a covariance."""
    cov = getattr(old, "cov", None)
    if cov is None:
        return float("nan")
    chol = np.linalg.cholesky(cov)
    diff = np.atleast_2d(np.asarray(new.mean(feats), float) - np.asarray(old.mean(feats), float))
    white = np.linalg.solve(chol, diff.T)
    return float(np.sqrt(np.mean(np.sum(white * white, axis=0))))


def _refits_relative(policy, settings: CrepsSettings) -> bool:
    return settings.relative_refit and hasattr(policy, "fit_relative")


def refit(policy, omegas: np.ndarray, weights: np.ndarray, feats: np.ndarray | None,
          log_sampling: np.ndarray, settings: CrepsSettings,
          base_weights: np.ndarray | None = None) -> tuple[object, float, float]:
    """Refit ``policy`` to the CREPS weights; returns (new policy, its KL to the old, step).

    ``log_sampling`` are the log densities the samples were drawn with (for the KL
    estimate of policies without a closed form). With ``settings.relative_refit`` (and a
    policy with ``fit_relative``, the Gaussian) the refit is measured relative to the
    current policy against the sampling weights ``base_weights`` (uniform if None); a
    policy without it (importance sampling, whose particles are the samples) refits
    plainly. With ``settings.limit_policy_kl`` a refit beyond epsilon is pulled back along
    the line to the old policy.
    """
    if _refits_relative(policy, settings):
        new = policy.fit_relative(omegas, weights, base_weights, contexts=feats)
    else:
        new = policy.fit(omegas, weights, contexts=feats)
    policy_kl = _policy_kl(new, policy, omegas, feats, log_sampling)
    if settings.limit_policy_kl and policy_kl > settings.epsilon:
        return _pull_back(policy, new, settings.epsilon, feats)
    return new, policy_kl, 1.0


def _policy_kl(new, old, omegas: np.ndarray, feats: np.ndarray | None,
               log_sampling: np.ndarray) -> float:
    """KL(new || old): closed form where the policy has one, else on the samples."""
    if hasattr(new, "kl_divergence") and type(new) is type(old):
        return float(new.kl_divergence(old, contexts=feats))
    log_new = new.log_density(omegas, contexts=feats)
    log_old = old.log_density(omegas, contexts=feats)
    log_w = log_new - log_sampling
    w = np.exp(log_w - log_w.max())
    return float(max(w @ (log_new - log_old) / w.sum(), 0.0))


def _pull_back(old, new, epsilon: float, feats: np.ndarray | None):
    """The largest step t from ``old`` towards ``new`` with KL(policy_t || old) <= epsilon.

    Returns (policy, its KL, t). KL grows continuously from 0 at t = 0; bisection to 1e-6
    keeps the answer on the safe side of the bound.
    """
    if not hasattr(old, "interpolate"):
        raise TypeError(f"limit_policy_kl needs a policy with interpolate(), "
                        f"not {type(old).__name__}")
    lo, hi = 0.0, 1.0
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        if old.interpolate(new, mid).kl_divergence(old, contexts=feats) <= epsilon:
            lo = mid
        else:
            hi = mid
    policy = old.interpolate(new, lo)
    return policy, float(policy.kl_divergence(old, contexts=feats)), lo


def run(
    search: ConstrainedREPS,
    rollout: BatchRollout,
    n_iterations: int,
    callback: Callable[[IterationRecord], None] | None = None,
) -> list[IterationRecord]:
    """Algorithm 1: ``n_iterations`` rounds of ask -> batch rollout -> tell -> update."""
    records = []
    for _ in range(n_iterations):
        candidates = search.ask()
        omegas = np.array([c.omega for c in candidates])
        contexts = None if candidates[0].context is None else np.array(
            [c.context for c in candidates])
        rewards, constraints = rollout(omegas, contexts)
        rewards = np.asarray(rewards, dtype=float)
        constraints = np.asarray(constraints, dtype=float).reshape(len(candidates), -1)
        for c, r, k in zip(candidates, rewards, constraints, strict=True):
            search.tell(c.id, r, k)
        record = search.update()
        records.append(record)
        if callback is not None:
            callback(record)
    return records
