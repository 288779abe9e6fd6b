"""CMA-ES (pycma) as a search beside :class:`~creps_ros.core.search.ConstrainedREPS`: ask a
batch of parameter vectors, tell their rewards and constraint values.

The constraints (expected safety and within-limits, each at least its bound) go through
pycma's augmented-Lagrangian handling, per sample. Every random draw comes from the
search's own seeded Generator, and the whole object pickles, so a run checkpoints.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np


class NormalDraws:
    """pycma's normal draws from a run's own Generator (pycma's default is numpy's global
    one, which any other code could move); picklable with its state."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


class CmaesSearch:
    """CMA-ES with two expectation constraints: ask a batch, tell the batch's outcomes."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, samples: int, seed: int,
                 min_safety: float, min_within: float) -> None:
        with warnings.catch_warnings():  # an optional archive package pycma can use
            warnings.filterwarnings("ignore", message=".*moarchiving.*")
            import cma

            self.es = cma.CMAEvolutionStrategy(
                list(mean), 1.0, {"popsize": samples, "CMA_stds": list(std),
                                  "seed": seed + 1, "randn": NormalDraws(seed),
                                  "verbose": -9, "tolstagnation": 0, "tolfun": 0,
                                  "tolx": 0})
            self._outcomes: dict[bytes, tuple[float, float, float]] = {}
            self.bounds = (min_safety, min_within)
            # No log files: pycma's augmented Lagrangian makes ./outcmaes/ when it is
            # created (its loggers exist before `logging` can be set) and writes there
            # every iteration unless logging=0. Its module's documented switch is the
            # _Logger name; it is swapped only while the (otherwise lazy) object is made.
            import cma.constraints_handler as handler

            self.al = cma.ConstrainedFitnessAL(self._f, self._g, dimension=len(mean),
                                               archives=False, logging=0)
            real_logger = handler._Logger
            handler._Logger = cma.logger.LoggerDummy
            try:
                _ = self.al.al
            finally:
                handler._Logger = real_logger

    def _f(self, x: Any) -> float:
        return -self._outcomes[np.asarray(x, float).tobytes()][0]

    def _g(self, x: Any) -> list[float]:
        _, safe, within = self._outcomes[np.asarray(x, float).tobytes()]
        return [self.bounds[0] - safe, self.bounds[1] - within]

    def ask(self) -> np.ndarray:
        return np.array(self.es.ask(), dtype=float)

    def tell(self, xs: np.ndarray, rewards: np.ndarray, cons: np.ndarray) -> None:
        self._outcomes = {x.tobytes(): (float(r), float(c[0]), float(c[1]))
                          for x, r, c in zip(xs, rewards, cons, strict=True)}
        self.es.tell(list(xs), [self.al(x) for x in xs])
        self.al.update(self.es)

    def mean(self) -> np.ndarray:
        return np.asarray(self.es.mean, dtype=float)

    def std(self) -> np.ndarray:
        return np.asarray(self.es.sigma * self.es.sigma_vec.scaling
                          * np.sqrt(np.diag(self.es.C)), dtype=float)

    def cov(self) -> np.ndarray:
        """The search distribution's covariance: sigma^2 D C D (D: pycma's scaling)."""
        d = np.asarray(self.es.sigma_vec.scaling, dtype=float) * np.ones(len(self.es.mean))
        return float(self.es.sigma) ** 2 * (d[:, None] * np.asarray(self.es.C) * d[None, :])
