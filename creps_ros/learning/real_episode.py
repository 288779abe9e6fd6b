"""Measuring one episode on the robot: reward and constraints from odometry, unsafe
events and the controller's saturation flags, with the task's one definition
(:mod:`creps_ros.core.task`).

The learner node feeds an :class:`EpisodeMeter` the messages that arrive while an
episode runs and asks it for the :class:`EpisodeMeasurement` at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from creps_ros.core import task

__all__ = ["MAX_PLAUSIBLE_REWARD", "EpisodeMeasurement", "EpisodeMeter"]

#: |reward| beyond this (driving 10x the commanded distance, or as far backwards) is an
#: odometry fault, not an episode: it would dominate every later update
MAX_PLAUSIBLE_REWARD = 10.0


@dataclass(frozen=True)
class EpisodeMeasurement:
    reward: float
    distance: float
    safe: bool
    #: fraction of controller states whose command was within the flipper limits
    within_limits: float
    n_events: int
    #: the first ``keep_events`` unsafe events, as received
    events: list[dict] = field(default_factory=list)
    #: fraction of controller states in the safe pose (watchdog, stale sensors, no policy)
    safe_pose_fraction: float = 0.0

    @property
    def constraints(self) -> list[float]:
        return task.constraints(self.safe, self.within_limits)


class EpisodeMeter:
    """Accumulates one episode; ``start`` resets it."""

    def __init__(self, keep_events: int = 10) -> None:
        self.keep_events = keep_events
        self.start((0.0, 0.0, 0.0))

    def start(self, pose: tuple[float, float, float], time: float = 0.0) -> None:
        """Begin at ``pose`` = (x, y, yaw) from odometry, at ``time`` [s] (node clock)."""
        self._start = pose
        self._events: list[dict] = []
        self._n_events = 0
        self._saturated_sum = 0.0
        self._states = 0
        self._safe_pose_states = 0
        #: the last state's time and whether it was the safe pose (None: no state yet)
        self._last: tuple[float, bool] | None = None
        self._t0 = time
        self._safe_pose_time = 0.0

    def on_unsafe_event(self, event: dict) -> None:
        self._n_events += 1
        if len(self._events) < self.keep_events:
            self._events.append(event)

    def on_saturation(self, flag: float, policy_ran: bool = True,
                      time: float | None = None) -> None:
        """One controller state: its saturated flag (1: the command hit a joint limit),
        whether the certified policy decided the command (False: the safe pose), and when
        it arrived [s] (node clock; None: one state per time step of unknown length)."""
        self._saturated_sum += flag
        self._states += 1
        self._safe_pose_states += 0 if policy_ran else 1
        if time is not None:
            self._advance(time)
            self._last = (time, not policy_ran)

    def _advance(self, time: float) -> None:
        """Charge the time since the last state to that state's mode: the controller
        publishes one state per command, at the IMU's rate while the policy runs and at
        its watchdog rate in the safe pose, so counting states would not measure time."""
        if self._last is not None and self._last[1]:
            self._safe_pose_time += max(time - self._last[0], 0.0)

    def safe_pose_time(self, end: float) -> float:
        """Time [s] in the safe pose from the first state to ``end`` (node clock)."""
        last, total = self._last, self._safe_pose_time
        if last is not None and last[1]:
            total += max(end - last[0], 0.0)
        return total

    def abort_reason(self, end: float, max_safe_pose_time: float) -> str | None:
        """Why the episode that ended at ``end`` [s] (node clock) must not enter an update,
        or None: the controller held its safe pose (watchdog, stale sensors) for longer
        than ``max_safe_pose_time`` [s] in total, so the policy did not drive it."""
        held = self.safe_pose_time(end)
        if held > max_safe_pose_time:
            return (f"the controller held its safe pose for {held:.2f} s of "
                    f"{end - self._t0:g} s ({self._safe_pose_states} of {self._states} "
                    f"states; watchdog or stale sensors)")
        return None

    def finish(self, end_xy: tuple[float, float], speed: float, duration: float
               ) -> EpisodeMeasurement:
        """The episode's figures; ValueError if the reward is not finite or not plausible
        (|reward| > MAX_PLAUSIBLE_REWARD, e.g. an odometry jump to 1e70), so that such an
        episode is never recorded."""
        distance = task.forward_distance(self._start, end_xy)
        reward = task.traverse_reward(distance, speed, duration)
        if not math.isfinite(reward) or abs(reward) > MAX_PLAUSIBLE_REWARD:
            raise ValueError(f"reward {reward:.4g} is not plausible (odometry from "
                             f"({self._start[0]:.4g}, {self._start[1]:.4g}) to "
                             f"({end_xy[0]:.4g}, {end_xy[1]:.4g}) in {duration:g} s at "
                             f"{speed:g} m/s)")
        within = 1.0 - self._saturated_sum / self._states if self._states else 1.0
        return EpisodeMeasurement(
            reward=reward, distance=distance, safe=self._n_events == 0, within_limits=within,
            n_events=self._n_events, events=list(self._events),
            safe_pose_fraction=self._safe_pose_states / self._states if self._states else 0.0)
