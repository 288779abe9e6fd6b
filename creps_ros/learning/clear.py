"""Ending an episode on the robot once it has crossed: the simulator's "clear" stop.

An episode's reward is the distance driven along the start heading in ``duration`` as a
fraction of what the commanded speed would cover (:mod:`creps_ros.core.task`). Once the
whole robot is past the obstacle and drives steadily on flat ground, the rest of that
distance is known: it is the measured speed times the time left. The simulator stops its
rollouts there (:mod:`creps_ros.sim.episode`, ``Termination.CLEAR``) and adds that
distance; :class:`ClearWatch` applies the same rule to the messages the learner receives
on the robot, so an episode that has crossed ends early with the reward it would have
earned, and the robot does not drive on for the rest of the duration.

"Past the obstacle" is a distance along the start heading (``ClearRule.distance``), which
the operator knows for a course (for the embedded robot the simulator computes it:
:func:`creps_ros.sim.episode.clear_distance`); "steady" is the body pitch and both
flipper commands within ``steady_pitch`` / ``steady_flipper`` (peak to peak) and the speed
over ground within ``steady_speed`` of the commanded one, all over the last
``settle_time``. As in the simulator, the robot must be past the line now; the steady
window may begin before it.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

__all__ = ["ClearRule", "ClearWatch"]


@dataclass(frozen=True)
class ClearRule:
    """When an episode on the robot has crossed (``distance`` <= 0: never, the episode runs
    its whole duration)."""

    #: along the start heading [m] beyond which the whole robot is past the obstacle
    distance: float = 0.0
    #: how long the robot must have been steady past that distance [s]
    settle_time: float = 0.5
    #: peak-to-peak body pitch over settle_time [rad]
    steady_pitch: float = 0.005
    #: peak-to-peak of each flipper command over settle_time [rad]
    steady_flipper: float = 0.005
    #: |speed over ground - commanded speed| [m/s]
    steady_speed: float = 0.02

    def __post_init__(self) -> None:
        for name in ("distance", "settle_time", "steady_pitch", "steady_flipper",
                     "steady_speed"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.settle_time <= 0 or min(self.steady_pitch, self.steady_flipper,
                                        self.steady_speed) < 0:
            raise ValueError("settle_time must be > 0 and the tolerances >= 0")

    @property
    def enabled(self) -> bool:
        return self.distance > 0


class ClearWatch:
    """Watches one episode: feed it the odometry distance and the controller states as
    they arrive (node-clock times), ask :meth:`clear` after each control period. The
    three may be called from different threads."""

    def __init__(self, rule: ClearRule, speed: float) -> None:
        self.rule = rule
        self.speed = float(speed)
        # samples of the last settle_time, and since when each stream is uninterrupted
        self._odom: deque[tuple[float, float]] = deque()
        self._states: deque[tuple[float, float, float, float]] = deque()
        self._odom_since: float | None = None
        self._states_since: float | None = None
        self._lock = threading.Lock()

    def on_distance(self, time: float, distance: float) -> None:
        """Distance along the start heading [m] at ``time`` [s]."""
        if not (math.isfinite(time) and math.isfinite(distance)):
            return
        with self._lock:
            if self._odom_since is None:
                self._odom_since = float(time)
            self._odom.append((float(time), float(distance)))
            self._trim(self._odom, time)

    def on_state(self, time: float, pitch: float, front: float, rear: float,
                 policy_ran: bool) -> None:
        """One controller state; a state in the safe pose is not steady driving, so the
        window starts again after it."""
        with self._lock:
            if not policy_ran or not all(map(math.isfinite, (time, pitch, front, rear))):
                self._states.clear()
                self._states_since = None
                return
            if self._states_since is None:
                self._states_since = float(time)
            self._states.append((float(time), float(pitch), float(front), float(rear)))
            self._trim(self._states, time)

    def _trim(self, q: deque, now: float) -> None:
        start = now - self.rule.settle_time
        while q and q[0][0] <= start:
            q.popleft()

    def clear(self, now: float) -> float | None:
        """The measured speed [m/s] if the robot is past the line and has driven steadily
        for the last ``settle_time`` up to ``now``, else None."""
        with self._lock:
            return self._clear(now)

    def _clear(self, now: float) -> float | None:
        r = self.rule
        if not r.enabled or self._odom_since is None or self._states_since is None:
            return None
        self._trim(self._odom, now)
        self._trim(self._states, now)
        covered = min(now - self._odom_since, now - self._states_since) >= r.settle_time
        if not covered or len(self._odom) < 2 or len(self._states) < 2:
            return None
        (t0, d0), (t1, d1) = self._odom[0], self._odom[-1]
        if d1 < r.distance or t1 <= t0:
            return None
        speed = (d1 - d0) / (t1 - t0)
        if abs(speed - self.speed) > r.steady_speed:
            return None
        for k, tol in ((1, r.steady_pitch), (2, r.steady_flipper), (3, r.steady_flipper)):
            values = [s[k] for s in self._states]
            if max(values) - min(values) > tol:
                return None
        return speed
