"""Load an upper-level policy file of any kind (the one place that knows every kind).

``policy_io`` holds the file format the policy classes share; this module sits above
them, so that a new kind of policy is one more import here, not a circle.
"""

from __future__ import annotations

import os
from os import PathLike
from typing import Any

import numpy as np

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.importance import ImportanceSamplingPolicy
from creps_ros.core.policy_io import (
    KIND_LINEAR_GAUSSIAN,
    PolicyFormatError,
    check_header,
    read_policy_file,
)
from creps_ros.core.upper_policy import UpperLevelPolicy

__all__ = ["POLICY_KINDS", "context_free", "initial_policy", "load_policy",
           "policy_from_dict"]

#: the upper-level policy kinds by their configuration name
POLICY_KINDS = ("gaussian", "importance_sampling")


def policy_from_dict(data: dict[str, Any]) -> UpperLevelPolicy:
    """Build whichever policy class the document's ``kind`` names."""
    kind = check_header(data)
    if kind == KIND_LINEAR_GAUSSIAN:
        return LinearGaussianPolicy.from_dict(data)
    return ImportanceSamplingPolicy.from_dict(data)


def load_policy(path: str | PathLike[str]) -> UpperLevelPolicy:
    """Load a policy file of any known kind."""
    data = read_policy_file(path)
    try:
        return policy_from_dict(data)
    except PolicyFormatError as exc:
        raise PolicyFormatError(f"{os.fspath(path)}: {exc}") from exc


def initial_policy(kind: str, mean: Any, std: Any) -> UpperLevelPolicy:
    """A new policy of ``kind`` (POLICY_KINDS): N(mean, diag(std^2)) over omega."""
    mean_arr = np.asarray(mean, dtype=float)
    cov = np.diag(np.square(np.asarray(std, dtype=float)))
    if kind == "gaussian":
        return LinearGaussianPolicy(mean_arr, cov)
    if kind == "importance_sampling":
        return ImportanceSamplingPolicy.from_gaussian(mean_arr, cov)
    raise ValueError(f"policy kind must be one of {POLICY_KINDS}, got {kind!r}")


def context_free(policy: UpperLevelPolicy, where: str) -> UpperLevelPolicy:
    """``policy`` if it takes no context; ValueError naming ``where`` otherwise (e.g. a
    contextual experiment's policy given where the learner needs one policy for one
    obstacle)."""
    n = int(getattr(policy, "n_features", 0))
    if n:
        raise ValueError(f"{where}: the policy has {n} context feature(s); a context-free "
                         f"policy is needed here (a contextual one is sampled per context)")
    return policy
