"""An independent oracle for the CREPS update: the primal solved by a generic conic solver.

The KL ball is an exponential-cone constraint (``rel_entr``), so cvxpy hands the problem
to Clarabel, an interior-point solver that shares no code and no method with the
package's dual Newton solver. Its answers are accurate to its tolerances (about 1e-8 in
objective and feasibility at these sizes); tests compare against it within 1e-6.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

#: how closely the oracle's objective and constraint values can be trusted when Clarabel
#: reports an optimum at its full tolerances (1e-8 in gap and feasibility)
ORACLE_TOL = 1e-6


@dataclass(frozen=True)
class OracleResult:
    status: str          # "optimal" or "infeasible"
    weights: np.ndarray | None
    value: float
    #: False when Clarabel stopped at its reduced tolerances (gap 5e-5, feasibility 1e-4:
    #: cvxpy's "optimal_inaccurate", e.g. a held level at the very edge of what the ball
    #: reaches, where the feasible set has no interior). A feasibility error of 1e-4 in
    #: the KL bound moves the optimum by its square root, so such a value says nothing at
    #: the accuracy the tests need, and they skip it.
    accurate: bool = True


@dataclass(frozen=True)
class Lexicographic:
    """The oracle's lexicographic answer, one entry per constraint."""

    best: np.ndarray       # the value each constraint reaches in its own stage
    reachable: list[bool]  # whether its bound was reachable
    accurate: list[bool]   # whether the oracle solved its stage at full accuracy


def solve_primal(objective: np.ndarray, c: np.ndarray, lower: np.ndarray, phi: np.ndarray,
                 eps: float, q: np.ndarray | None = None) -> OracleResult:
    """max_p p·objective s.t. KL(p||q) <= eps, p·c_j >= lower_j, p·phi = q·phi."""
    n = objective.size
    q = np.full(n, 1.0 / n) if q is None else np.asarray(q, float) / np.sum(q)
    p = cp.Variable(n, nonneg=True)
    cons = [cp.sum(p) == 1, cp.sum(cp.rel_entr(p, q)) <= eps]
    if c.shape[1]:
        cons.append(c.T @ p >= lower)
    if phi.shape[1]:
        cons.append(phi.T @ p == q @ phi)
    prob = cp.Problem(cp.Maximize(objective @ p), cons)
    with warnings.catch_warnings():
        # an inaccurate answer is reported in the result (accurate=False), not as a warning
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        prob.solve(solver=cp.CLARABEL)
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return OracleResult("infeasible", None, float("nan"),
                            accurate=prob.status == cp.INFEASIBLE)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise RuntimeError(f"oracle failed: {prob.status}")
    w = np.clip(np.asarray(p.value, float), 0.0, None)
    return OracleResult("optimal", w / w.sum(), float(prob.value),
                        accurate=prob.status == cp.OPTIMAL)


def lexicographic_constraints(c: np.ndarray, b: np.ndarray, phi: np.ndarray, eps: float,
                              order: list[int], q: np.ndarray | None = None,
                              holds: np.ndarray | None = None) -> Lexicographic:
    """Best expected constraint values in priority order, each earlier one kept.

    Constraint ``order[0]`` is maximised within the KL ball; it is then held at its bound
    if it reached it, else at its best value (less ``ORACLE_TOL``), and the next one is
    maximised, and so on. With ``holds``, a constraint whose bound was out of reach is
    held at ``holds`` instead (e.g. the values another solver reached: a later stage's
    best moves with the square root of an earlier stage's slack, so two solvers are
    only comparable stage by stage under the same holds). Returns the value each
    constraint reaches in its own stage, whether its bound was reachable and whether the
    oracle's answer for it is accurate (a stage after an inaccurate one is not).
    """
    best = np.zeros(c.shape[1])
    reachable = [False] * c.shape[1]
    accurate = [False] * c.shape[1]
    trusted = True
    held: list[int] = []
    lower = np.zeros(0)
    for j in order:
        res = solve_primal(c[:, j], c[:, held], lower, phi, eps, q)
        assert res.status == "optimal", "held levels are reachable by construction"
        best[j] = res.value
        trusted = trusted and res.accurate
        accurate[j] = trusted
        reachable[j] = res.value >= b[j] - ORACLE_TOL
        held.append(j)
        if reachable[j]:
            level = b[j]
        else:
            level = res.value - ORACLE_TOL if holds is None else min(holds[j], res.value)
        lower = np.append(lower, level)
    return Lexicographic(best, reachable, accurate)
