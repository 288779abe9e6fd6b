"""Load an upper-level policy file of any kind (the one place that knows every kind).

``policy_io`` holds the file format the policy classes share; this module sits above
them, so that a new kind of policy is one more import here, not a circle.
"""

from __future__ import annotations

import os
from os import PathLike
from typing import Any

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.importance import ImportanceSamplingPolicy
from creps_ros.core.policy_io import (
    KIND_LINEAR_GAUSSIAN,
    PolicyFormatError,
    check_header,
    read_policy_file,
)
from creps_ros.core.upper_policy import UpperLevelPolicy

__all__ = ["load_policy", "policy_from_dict"]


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
