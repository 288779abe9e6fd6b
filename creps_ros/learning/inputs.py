"""What the learner reads from other nodes, parsed with bounds (no ROS).

Two JSON strings reach the learner from outside: the flipper controller's
``active_policy`` (which certified candidate runs, with its omega: recorded with
every real episode) and the robot's ``unsafe_events``. Both are parsed by
:func:`creps_ros.common.wire.parse_json` (size capped before parsing, depth and integer
size bounded) and shape-checked; each function returns a valid value or raises
:class:`~creps_ros.common.wire.InputError`, never anything else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from creps_ros.common.wire import (
    InputError,
    bounded_str,
    finite_float,
    finite_vector,
    parse_json,
    require_object,
)
from creps_ros.core.flipper_policy import N_PARAMS

#: longest ``active_policy`` message accepted [bytes]; the controller's are ~250 B
MAX_ACTIVE_POLICY_BYTES = 4096
#: longest ``unsafe_events`` message accepted [bytes]; sim_rover's are ~100 B
MAX_UNSAFE_EVENT_BYTES = 4096
#: most fields an unsafe event may carry
MAX_EVENT_FIELDS = 32


@dataclass(frozen=True)
class ActivePolicy:
    """The certified policy the controller reports running."""

    candidate_id: str
    omega: tuple[float, ...]


def parse_active_policy(text: object) -> ActivePolicy:
    """``{"candidate_id": str, "omega": [6 finite numbers], ...}`` -> :class:`ActivePolicy`
    (other fields are ignored)."""
    doc = require_object(parse_json(text, max_bytes=MAX_ACTIVE_POLICY_BYTES,
                                    what="active_policy"),
                         ("candidate_id", "omega"), "active_policy")
    return ActivePolicy(bounded_str(doc["candidate_id"], "candidate_id"),
                        finite_vector(doc["omega"], N_PARAMS, "omega"))


def parse_unsafe_event(text: object) -> dict[str, Any]:
    """An unsafe event: a JSON object with a string ``cause`` whose values are all
    scalars (null, bool, finite number, string of <= 128 characters); returned as a
    flat dict safe to store and serialise."""
    doc = require_object(parse_json(text, max_bytes=MAX_UNSAFE_EVENT_BYTES,
                                    what="unsafe event"), ("cause",), "unsafe event")
    if len(doc) > MAX_EVENT_FIELDS:
        raise InputError(f"unsafe event has {len(doc)} fields (at most {MAX_EVENT_FIELDS})")
    event: dict[str, Any] = {}
    for key, value in doc.items():
        name = bounded_str(key, "unsafe event field name")
        if value is None or isinstance(value, bool):
            event[name] = value
        elif isinstance(value, str):
            event[name] = bounded_str(value, f"unsafe event {name!r}")
        elif isinstance(value, (int, float)):
            event[name] = finite_float(value, f"unsafe event {name!r}")
        else:
            raise InputError(f"unsafe event field {name!r} must be a scalar")
    bounded_str(event["cause"], "unsafe event cause")
    return event


__all__ = ["ActivePolicy", "MAX_ACTIVE_POLICY_BYTES", "MAX_UNSAFE_EVENT_BYTES",
           "parse_active_policy", "parse_unsafe_event"]
