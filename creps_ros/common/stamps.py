"""Times as integers of nanoseconds, exactly: the one home of the arithmetic behind
builtin_interfaces ``Time`` / ``Duration`` (``sec`` + ``nanosec``) and float seconds.

A float of seconds becomes the nearest nanosecond exactly (:func:`ns_from_seconds`, through
:class:`fractions.Fraction`), and nanoseconds become the nearest float (Python's integer
division is correctly rounded), so a time.time() value survives a round trip through a
stamp bit for bit. Works on anything with ``sec`` and ``nanosec`` (a typed message, or one
decoded from a bag).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

__all__ = ["NS_PER_S", "ns_from_seconds", "ns_of", "seconds_of"]

NS_PER_S = 1_000_000_000


def ns_from_seconds(seconds: float) -> int:
    """The nanosecond nearest to ``seconds`` (non-finite: 0)."""
    return round(Fraction(seconds) * NS_PER_S) if math.isfinite(seconds) else 0


def ns_of(stamp: Any) -> int:
    """A Time or a Duration (``sec``, ``nanosec``) in nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def seconds_of(stamp: Any) -> float:
    """A Time or a Duration in seconds: the float nearest to its nanoseconds."""
    return ns_of(stamp) / NS_PER_S
