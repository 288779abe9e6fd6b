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

    def start(self, pose: tuple[float, float, float]) -> None:
        """Begin at ``pose`` = (x, y, yaw) from odometry."""
        self._start = pose
        self._events: list[dict] = []
        self._n_events = 0
        self._saturated_sum = 0.0
        self._states = 0
        self._safe_pose_states = 0

    def on_unsafe_event(self, event: dict) -> None:
        self._n_events += 1
        if len(self._events) < self.keep_events:
            self._events.append(event)

    def on_saturation(self, flag: float, policy_ran: bool = True) -> None:
        """One controller state: its saturated flag (1: the command hit a joint limit) and
        whether the certified policy decided the command (False: the safe pose)."""
        self._saturated_sum += flag
        self._states += 1
        self._safe_pose_states += 0 if policy_ran else 1

    def abort_reason(self, duration: float, max_safe_pose_time: float) -> str | None:
        """Why the episode so far must not enter an update, or None: the controller held
        its safe pose (watchdog, stale sensors) for longer than ``max_safe_pose_time`` [s]
        of ``duration`` in total, so the policy did not drive the episode."""
        if not self._states:
            return None  # no controller state arrived: nothing says the policy did not run
        held = duration * self._safe_pose_states / self._states
        if held > max_safe_pose_time:
            return (f"the controller held its safe pose for {held:.1f} s of {duration:g} s "
                    f"({self._safe_pose_states} of {self._states} states; watchdog or stale "
                    f"sensors)")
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
