"""Field types several interfaces share: times, durations and named constraint values.

The messages of times and durations (their arithmetic: :mod:`creps_ros.common.stamps`),
and the conversions between ``ConstraintValue[]`` and the constraint vectors of
:mod:`creps_ros.core.task` (in the order of ``CONSTRAINT_NAMES``).

Readers take anything with the message's attributes (a typed message, or one decoded from a
bag by mcap_ros2) and return plain values; :func:`constraint_vector` raises
:class:`~creps_ros.common.wire.InputError` for values it cannot read.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from creps_ros_interfaces.msg import ConstraintValue as ConstraintValueMsg

from creps_ros.common.stamps import NS_PER_S, ns_from_seconds
from creps_ros.common.wire import InputError
from creps_ros.core.task import CONSTRAINT_NAMES, constraints_by_name

__all__ = ["constraint_msgs", "constraint_vector", "duration_msg", "time_msg", "time_msg_ns"]


def time_msg_ns(ns: int) -> TimeMsg:
    """Nanoseconds as builtin_interfaces/Time (negative times are clamped to 0: Time has
    no sign)."""
    ns = max(int(ns), 0)
    return TimeMsg(sec=min(ns // NS_PER_S, 2**31 - 1), nanosec=ns % NS_PER_S)


def time_msg(seconds: float) -> TimeMsg:
    """Seconds as builtin_interfaces/Time, the nearest nanosecond (non-finite: 0)."""
    return time_msg_ns(ns_from_seconds(seconds))


def duration_msg(seconds: float) -> DurationMsg:
    """Seconds as builtin_interfaces/Duration (``sec`` may be negative, ``nanosec`` is
    0..1e9-1 as the definition says; non-finite: 0)."""
    ns = ns_from_seconds(seconds)
    sec = max(min(ns // NS_PER_S, 2**31 - 1), -(2**31))
    return DurationMsg(sec=sec, nanosec=ns % NS_PER_S)


def constraint_msgs(values: Sequence[float]) -> list[ConstraintValueMsg]:
    """A constraint vector (``CONSTRAINT_NAMES`` order) as named values; an empty vector
    (nothing measured) gives none."""
    values = list(values)
    if values and len(values) != len(CONSTRAINT_NAMES):
        raise ValueError(f"{len(values)} constraint values for {len(CONSTRAINT_NAMES)} "
                         f"constraints ({', '.join(CONSTRAINT_NAMES)})")
    return [ConstraintValueMsg(name=n, value=float(v))
            for n, v in zip(CONSTRAINT_NAMES, values, strict=False)]


def constraint_vector(msgs: Iterable[Any]) -> list[float]:
    """Named constraint values back as the vector (``CONSTRAINT_NAMES`` order); none:
    empty. InputError when a name is unknown, repeated or missing
    (:func:`creps_ros.core.task.constraints_by_name`)."""
    try:
        return constraints_by_name((str(m.name), float(m.value)) for m in msgs)
    except ValueError as exc:
        raise InputError(str(exc)) from None
