"""Measuring one episode on the robot: reward and constraints from odometry, unsafe
events and the controller's saturation flags, with the task's one definition
(:mod:`creps_ros.core.task`).

The learner node feeds an :class:`EpisodeMeter` the messages that arrive while an
episode runs (and reads its :meth:`~EpisodeMeter.distance` and
:attr:`~EpisodeMeter.pitch` for the action's feedback), asks it for the
:class:`EpisodeMeasurement` at the end, and records the episode with
:func:`record_real_episode`, which gives the :class:`EpisodeOutcome` it answers with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from creps_ros.core import task
from creps_ros.learning.learner_state import EpisodeRecord, Learner

__all__ = ["MAX_PLAUSIBLE_REWARD", "SHIELDED", "EpisodeMeasurement", "EpisodeMeter",
           "EpisodeOutcome", "is_shielded", "record_real_episode", "shield_abort_reason"]

#: the outcome, and how the abort reason begins, of an episode the controller's tilt shield
#: ended: neither a crossing nor unsafe (no unsafe event), recorded as aborted (never in an
#: update: docs/method.md, "Shielded episodes")
SHIELDED = "shielded"


def shield_abort_reason(controller_reason: str) -> str:
    """The abort reason of an episode the shield ended, from the controller's reason."""
    return f"{SHIELDED}: {controller_reason}"


def is_shielded(abort_reason: str | None) -> bool:
    """Whether an episode aborted for ``abort_reason`` was ended by the tilt shield."""
    return abort_reason is not None and abort_reason.startswith(f"{SHIELDED}: ")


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
    #: the episode stopped once the robot had crossed; ``distance`` is what it drove, the
    #: reward adds this much for the time left at its measured speed
    #: (:func:`creps_ros.core.task.extrapolated_distance`)
    extrapolated: float = 0.0
    #: what the episode was driven with [m/s], [s]: its reward is a fraction of their product
    speed: float = math.nan
    duration: float = math.nan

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
        #: the last body pitch the controller reported [rad] (NaN: none yet)
        self.pitch = math.nan
        #: the controller's shield reason and when it first latched [s] (None: never)
        self.shield: tuple[str, float] | None = None

    @property
    def t0(self) -> float:
        """When the episode began [s] (node clock)."""
        return self._t0

    def distance(self, xy: tuple[float, float]) -> float:
        """Distance [m] along the start heading from the start to ``xy`` (so far)."""
        return task.forward_distance(self._start, xy)

    def on_pitch(self, pitch: float) -> None:
        """The body pitch of a controller state [rad]; a non-finite one is not kept."""
        if math.isfinite(pitch):
            self.pitch = float(pitch)

    def on_shield(self, reason: str, time: float) -> bool:
        """A controller state in the shield's recovery pose, with its reason; True for the
        first of the episode (the caller stops the episode then)."""
        if self.shield is not None:
            return False
        self.shield = (reason, float(time))
        return True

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

    def finish(self, end_xy: tuple[float, float], speed: float, duration: float,
               clear: tuple[float, float] | None = None) -> EpisodeMeasurement:
        """The episode's figures; ``clear`` = (measured speed [m/s], time left [s]) when it
        stopped early because the robot had crossed (:mod:`creps_ros.learning.clear`).
        ValueError if the reward is not finite or not plausible (|reward| >
        MAX_PLAUSIBLE_REWARD, e.g. an odometry jump to 1e70), so that such an episode is
        never recorded."""
        distance = task.forward_distance(self._start, end_xy)
        total = distance if clear is None else task.extrapolated_distance(distance, *clear)
        reward = task.traverse_reward(total, speed, duration)
        if not math.isfinite(reward) or abs(reward) > MAX_PLAUSIBLE_REWARD:
            raise ValueError(f"reward {reward:.4g} is not plausible (odometry from "
                             f"({self._start[0]:.4g}, {self._start[1]:.4g}) to "
                             f"({end_xy[0]:.4g}, {end_xy[1]:.4g}) in {duration:g} s at "
                             f"{speed:g} m/s)")
        within = 1.0 - self._saturated_sum / self._states if self._states else 1.0
        return EpisodeMeasurement(
            reward=reward, distance=distance, safe=self._n_events == 0, within_limits=within,
            n_events=self._n_events, events=list(self._events),
            safe_pose_fraction=self._safe_pose_states / self._states if self._states else 0.0,
            extrapolated=total - distance, speed=float(speed), duration=float(duration))


@dataclass(frozen=True)
class EpisodeOutcome:
    """How a request for an episode ended: refused (nothing recorded, ``record`` None),
    recorded, or recorded as aborted (``record.aborted`` says why)."""

    success: bool
    message: str
    record: EpisodeRecord | None = None
    measurement: EpisodeMeasurement | None = None

    @property
    def aborted(self) -> str | None:
        """Why the recorded episode does not count (None: it counts, or none recorded)."""
        return None if self.record is None else self.record.aborted


def record_real_episode(learner: Learner, candidate_id: str, omega: Sequence[float],
                        m: EpisodeMeasurement | None, aborted: str | None) -> EpisodeOutcome:
    """Record the episode the rover just drove with the bound candidate: as measured, or,
    with ``aborted`` (or without a measurement ``m``), as aborted: it uses up its
    candidate and never enters an update. ValueError as :meth:`Learner.record_episode`."""
    omega_arr = np.asarray(omega, float)
    if aborted is None and m is not None:
        rec = learner.record_episode(
            candidate_id, omega_arr, m.reward, m.constraints, source="real",
            extra={"distance": m.distance, "events": m.events, "n_events": m.n_events,
                   "safe_pose_fraction": m.safe_pose_fraction, "speed": m.speed,
                   "duration": m.duration,
                   **({"extrapolated": m.extrapolated} if m.extrapolated else {})})
        crossed = (f" + {m.extrapolated:.2f} m for the time left after crossing"
                   if m.extrapolated else "")
        return EpisodeOutcome(True, (
            f"episode {rec.episode_id}: reward {m.reward:.3f} (distance {m.distance:.2f} m"
            f"{crossed}), "
            f"safe {m.safe}, within limits {m.within_limits:.2f}; "
            f"{len(learner.pending_real_episodes())} since the last update"), rec, m)
    reason = aborted or "no measurement"
    n_cons = len(learner.settings.min_expected)
    extra = {} if m is None else {"reward": m.reward, "distance": m.distance,
                                  "events": m.events, "n_events": m.n_events,
                                  "safe_pose_fraction": m.safe_pose_fraction}
    if is_shielded(reason):   # an unsafe event despite the shield is unsafe, not shielded
        extra["outcome"] = "unsafe" if m is not None and m.n_events else SHIELDED
    if m is not None and math.isfinite(m.reward):
        reward, constraints = m.reward, m.constraints
    else:
        reward, constraints = 0.0, [0.0] * n_cons
    rec = learner.record_episode(candidate_id, omega_arr, reward, constraints, source="real",
                                 extra=extra, aborted=reason)
    return EpisodeOutcome(False, (f"episode {rec.episode_id} aborted ({reason}); recorded as "
                                  f"aborted, not used in updates: request a new policy"),
                          rec, m)
