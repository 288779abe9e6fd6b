"""Angles of a unit quaternion (x, y, z, w), in plain floats for per-step use.

The one home of these formulas: the simulator's detectors, the controller's pitch, the
learner's odometry and the perception frames all use them (the perception helpers
normalise first; these assume a unit quaternion).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["pitch_of", "roll_of", "tilt_of", "yaw_of"]


def pitch_of(q: Sequence[float]) -> float:
    """REP-103 pitch: rotation about the body y axis, positive = nose down [rad]."""
    x, y, z, w = q
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


def roll_of(q: Sequence[float]) -> float:
    """REP-103 roll: rotation about the body x axis, positive = left side up [rad]."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def tilt_of(q: Sequence[float]) -> float:
    """Angle between the body up axis and world up [rad] (pitch and roll together; the
    simulator's tip-over limit is on this angle); > pi/2 means upside down."""
    x, y, _z, _w = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))  # R[2, 2]


def yaw_of(q: Sequence[float]) -> float:
    """Heading of the body x axis about world z (the ROS yaw, atan2(R[1,0], R[0,0])) [rad]."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
