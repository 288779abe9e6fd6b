"""What the learner reads from other nodes, checked with bounds (no ROS).

Two typed messages reach the learner from outside and carry values it keeps: the flipper
controller's ``active_policy`` (creps_ros_interfaces/ActivePolicy: which certified
candidate runs, with its omega, recorded with every real episode) and the robot's
``unsafe_events`` (creps_ros_interfaces/UnsafeEvent). The node hands their fields over as
plain values; a field's type is fixed by the message, its value is not: a string may be
megabytes long and a float NaN or infinite. Each function returns a valid value or raises
:class:`~creps_ros.common.wire.InputError`, never anything else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from creps_ros.common.wire import InputError, bounded_str, finite_float, finite_vector
from creps_ros.core.flipper_policy import N_PARAMS


@dataclass(frozen=True)
class ActivePolicy:
    """The certified policy the controller reports running."""

    candidate_id: str
    omega: tuple[float, ...]


def parse_active_policy(candidate_id: object, omega: object) -> ActivePolicy:
    """The fields of an ``active_policy`` message (a candidate id of at most
    :data:`~creps_ros.common.wire.MAX_ID_CHARS` characters, 6 finite omega values as a
    list or tuple) -> :class:`ActivePolicy`."""
    return ActivePolicy(bounded_str(candidate_id, "candidate_id"),
                        finite_vector(omega, N_PARAMS, "omega"))


def parse_unsafe_event(time: object, episode_time: object, cause: object,
                       value: object) -> dict[str, Any]:
    """The fields of an ``unsafe_events`` message -> ``{"time", "episode_time", "cause",
    "value"}``: finite numbers and a cause of at most
    :data:`~creps_ros.common.wire.MAX_ID_CHARS` characters, a flat dict safe to store and
    serialise."""
    cause = bounded_str(cause, "unsafe event cause")
    if not cause:
        raise InputError("unsafe event without a cause")
    return {"time": finite_float(time, "unsafe event time"),
            "episode_time": finite_float(episode_time, "unsafe event episode_time"),
            "cause": cause, "value": finite_float(value, "unsafe event value")}


__all__ = ["ActivePolicy", "parse_active_policy", "parse_unsafe_event"]
