"""A short summary of an upper-level policy: the mean and the marginal standard deviations
of omega (what the learner's ``~/policy`` topic carries beside the whole document)."""

from __future__ import annotations

import numpy as np

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.importance import ImportanceSamplingPolicy
from creps_ros.core.upper_policy import UpperLevelPolicy


def policy_mean(policy: UpperLevelPolicy) -> np.ndarray:
    """The policy's mean omega; a contextual one at context 0."""
    if policy.n_features:
        return np.asarray(policy.mean(np.zeros(policy.n_features)), dtype=float)
    return np.asarray(policy.mean(), dtype=float)


def policy_std(policy: UpperLevelPolicy) -> np.ndarray:
    """Marginal standard deviations of omega: of the Gaussian's covariance, or of the
    particle mixture (the particles' weighted spread plus the kernel bandwidth); a
    contextual policy at context 0 (a Gaussian's covariance is context free, a particle
    policy's weights are taken unconditioned)."""
    if isinstance(policy, LinearGaussianPolicy):
        return np.sqrt(np.diag(np.asarray(policy.cov, dtype=float)))
    if isinstance(policy, ImportanceSamplingPolicy):
        particles = np.asarray(policy.particles, dtype=float)
        weights = np.asarray(policy.weights, dtype=float)
        spread = weights @ np.square(particles - weights @ particles)
        return np.sqrt(spread + np.diag(np.asarray(policy.bandwidth, dtype=float)))
    raise TypeError(f"no standard deviation for a {type(policy).__name__}")


__all__ = ["policy_mean", "policy_std"]
