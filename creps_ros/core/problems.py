"""Built-in test problems with known structure (no simulator needed).

* :func:`paper_toy` — the toy example of the paper (Fig. 2): omega ~ N(0.3, var 0.3),
  reward maximal at omega = 0, safe only for omega > 0.5.
* :class:`SafeRegionProblem` — a 6-parameter problem shaped like the flipper task:
  the reward optimum lies in an unsafe region, the safe region is the union of two
  half-spaces (so it is not convex), and a second constraint counts parameters
  within their limits. Optional context shifts the optimum linearly.

Rewards carry observation noise drawn from the caller's generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from creps_ros.core.creps import solve
from creps_ros.core.gaussian import LinearGaussianPolicy


def paper_toy(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of the paper's toy example: (omega (n,), reward (n,), safety (n,))."""
    omega = rng.normal(0.3, np.sqrt(0.3), size=n)
    return omega, -(omega**2), (omega > 0.5).astype(float)


@dataclass(frozen=True)
class SafeRegionProblem:
    """Reward peak in the unsafe region; safe if either half-space test passes.

    ``reward = exp(-|omega - optimum(s)|^2 / (2 width^2)) + noise``, with
    ``optimum(s) = optimum + gain @ s``; ``safe = (a1·omega >= c1) or (a2·omega >= c2)``;
    ``within_limits = all(|omega| <= limit)``. Constraint vector: (safe, within_limits).
    """

    n_params: int = 6
    width: float = 1.5
    limit: float = 2.5
    noise: float = 0.01
    context_gain: float = 0.0

    @property
    def optimum(self) -> np.ndarray:
        return np.array([0.2, -0.4, 0.3, 0.0, 0.2, -0.1])[: self.n_params]

    def _gain(self) -> np.ndarray:
        g = np.zeros((self.n_params, 1))
        g[0, 0] = self.context_gain
        g[2, 0] = -self.context_gain
        return g

    def safe(self, omegas: np.ndarray) -> np.ndarray:
        first = omegas[:, 0] + 0.5 * omegas[:, 2] >= 0.9
        second = omegas[:, 1] - omegas[:, 3] >= 1.0
        return (first | second).astype(float)

    def evaluate(
        self, omegas: np.ndarray, contexts: np.ndarray | None, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        omegas = np.atleast_2d(omegas)
        target = np.broadcast_to(self.optimum, omegas.shape)
        if contexts is not None:
            target = target + np.atleast_2d(contexts) @ self._gain().T
        dist2 = np.sum((omegas - target) ** 2, axis=1)
        reward = np.exp(-dist2 / (2 * self.width**2)) + self.noise * rng.normal(size=len(omegas))
        within = np.all(np.abs(omegas) <= self.limit, axis=1).astype(float)
        return reward, np.stack([self.safe(omegas), within], axis=1)


def paper_toy_update(seed: int, epsilon: float, n: int = 1000, min_safety: float = 0.6) -> dict:
    """One CREPS update on the paper's toy example (Fig. 2): feasible?, the reweighted
    safety, the safety of fresh samples from the refitted Gaussian, KL, mean, variance."""
    rng = np.random.default_rng(seed)
    omega, reward, safe = paper_toy(n, rng)
    res = solve(reward, safe, epsilon=epsilon, min_expected=min_safety)
    prior = LinearGaussianPolicy(np.array([0.3]), np.array([[0.3]]))
    refit = prior.fit(omega[:, None], res.weights)
    fresh = refit.sample(np.random.default_rng(seed + 10_000), n=100_000)[:, 0]
    return {"feasible": res.feasible, "reweighted": float(res.expected_constraints[0]),
            "fresh": float(np.mean(fresh > 0.5)), "kl": res.kl, "mean": float(refit.mean()[0]),
            "var": float(refit.cov[0, 0])}
