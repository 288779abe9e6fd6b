"""The Safe Traversal task (paper, section IV): what one episode scores.

One definition for the simulator (:mod:`creps_ros.sim.episode`) and the robot
(:mod:`creps_ros.learning.real_episode`): the reward is the distance driven along the
heading the episode started with, as a fraction of what the commanded speed would cover
in the episode's duration (1.0: crossed without losing time; ~0: stuck at the obstacle;
an episode that stops once it has crossed counts the rest at its measured speed:
:func:`extrapolated_distance`);
the constraints are (safe, fraction of control steps within the flipper limits).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

__all__ = ["CONSTRAINT_NAMES", "constraints", "constraints_by_name", "extrapolated_distance",
           "forward_distance", "traverse_reward"]

#: the constraint vector's entries, in the order CREPS receives them
CONSTRAINT_NAMES = ("safety", "within_limits")


def forward_distance(start: tuple[float, float, float], end_xy: tuple[float, float]) -> float:
    """Distance [m] from ``start`` = (x, y, yaw) to ``end_xy`` along the start heading."""
    x0, y0, yaw0 = start
    return (end_xy[0] - x0) * math.cos(yaw0) + (end_xy[1] - y0) * math.sin(yaw0)


def traverse_reward(distance: float, speed: float, duration: float) -> float:
    """The episode reward: ``distance / (speed * duration)``."""
    return distance / (speed * duration)


def extrapolated_distance(distance: float, speed: float, time_left: float) -> float:
    """The episode's distance for a robot stopped at ``distance`` [m] once it had crossed
    and was driving steadily at ``speed`` [m/s] with ``time_left`` [s] of the episode to
    go: what it would have covered by the end (the "clear" stop of the simulator and of
    the robot's episodes)."""
    return distance + speed * max(0.0, time_left)


def constraints(safe: bool, within_fraction: float) -> list[float]:
    """The constraint vector of one episode: [1 if safe else 0, within-limits fraction]."""
    return [1.0 if safe else 0.0, float(within_fraction)]


def constraints_by_name(pairs: Iterable[tuple[str, float]]) -> list[float]:
    """A constraint vector (``CONSTRAINT_NAMES`` order) from (name, value) pairs in any
    order; no pairs: empty (nothing measured). ValueError when a name is unknown, repeated
    or missing."""
    by_name: dict[str, float] = {}
    for name, value in pairs:
        if name not in CONSTRAINT_NAMES:
            raise ValueError(f"unknown constraint {str(name)[:40]!r} (known: "
                             f"{', '.join(CONSTRAINT_NAMES)})")
        if name in by_name:
            raise ValueError(f"constraint {name!r} given twice")
        by_name[name] = float(value)
    if not by_name:
        return []
    missing = [n for n in CONSTRAINT_NAMES if n not in by_name]
    if missing:
        raise ValueError(f"constraint values without {', '.join(missing)}")
    return [by_name[n] for n in CONSTRAINT_NAMES]
