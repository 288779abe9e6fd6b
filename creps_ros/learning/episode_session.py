"""One real episode as the learner runs it, without ROS: the robot's inputs in, one speed
command per tick out, and the episode's outcome recorded.

:class:`EpisodeSession` holds what an episode needs between the robot's messages and the
thread that runs it: the last good pose, the odometry/controller-state pairing
(:class:`~creps_ros.learning.drive.TickPairs`), the running drive
(:class:`~creps_ros.learning.drive.TickDrive`), the episode's measurement
(:class:`~creps_ros.learning.real_episode.EpisodeMeter`) and its clear stop. The node
converts each message and calls :meth:`~EpisodeSession.on_pose`,
:meth:`~EpisodeSession.on_state` or :meth:`~EpisodeSession.on_unsafe_event` (any thread);
its action thread calls :meth:`~EpisodeSession.run`, which waits for the reset, drives
tick by tick, judges whether the episode counts, and records it
(:func:`~creps_ros.learning.real_episode.record_real_episode`). :meth:`~EpisodeSession.stop`
(the operator's abort, a cancelled goal, the controller's tilt shield) ends it from any
thread: the rover stops and the episode is recorded as aborted.

Why an episode does not count, in the order it is decided: the operator's stop, no tick for
``tick_timeout`` wall seconds, the node shutting down, the active policy changing, a jump of
the robot's clock, a drive that never started, odometry that does not measure, and the
controller's safe pose held longer than ``max_safe_pose_time``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from creps_ros.learning.candidate import Candidate
from creps_ros.learning.clear import ClearRule, ClearWatch
from creps_ros.learning.drive import TickDrive, TickPairs
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.real_episode import (
    EpisodeMeter,
    EpisodeOutcome,
    record_real_episode,
    shield_abort_reason,
)

__all__ = ["CANCELLED", "OPERATOR", "EpisodeHooks", "EpisodeSession", "EpisodeSettings"]

#: why an episode stopped by the operator's abort, or by cancelling its goal, does not count
OPERATOR = "operator: abort_episode was called"
CANCELLED = "operator: the run_episode goal was cancelled"
#: period of the episode's feedback [wall s]
FEEDBACK_PERIOD = 0.1
#: an episode waiting for a tick says so this often [wall s]
TICK_LOG_PERIOD = 30.0

Pose2 = tuple[float, float, float]   # x, y, yaw


@dataclass(frozen=True)
class EpisodeSettings:
    """The learner's episode parameters (their ranges and meaning: the node's)."""

    reset_settle_time: float = 0.5
    tick_timeout: float = 30.0
    max_tick_gap: float = 1.0
    max_safe_pose_time: float = 5.0
    clear: ClearRule = ClearRule()

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> EpisodeSettings:
        """The settings from the learner's parameters as they are now (by their names)."""
        return cls(
            reset_settle_time=p["reset_settle_time"], tick_timeout=p["tick_timeout"],
            max_tick_gap=p["max_tick_gap"], max_safe_pose_time=p["max_safe_pose_time"],
            clear=ClearRule(distance=p["clear_distance"], settle_time=p["clear_settle_time"],
                            steady_pitch=p["clear_steady_pitch"],
                            steady_flipper=p["clear_steady_flipper"],
                            steady_speed=p["clear_steady_speed"]))


@dataclass(frozen=True)
class EpisodeHooks:
    """What :meth:`EpisodeSession.run` needs from the process that runs it."""

    #: the bound candidate (certified and reported active) and the binding's change count
    bound: Callable[[], tuple[Candidate | None, int]]
    #: place the robot at the start and say when [ns on the robot's clock; 0: unknown], or
    #: why it failed (a str); None: no reset (a real robot)
    reset: Callable[[], int | str] | None = None
    #: feedback while driving: (time since the start [s], distance [m], pitch [rad])
    feedback: Callable[[float, float, float], None] = lambda t, d, p: None
    #: whether the episode's goal was cancelled
    cancelled: Callable[[], bool] = lambda: False
    #: whether the process still runs (False: shutting down)
    ok: Callable[[], bool] = lambda: True
    #: a warning for the log (at most one per TICK_LOG_PERIOD)
    warn: Callable[[str], None] = lambda text: None


class EpisodeSession:
    """The learner's real episodes, one at a time; ``send_speed`` commands the tracks (a
    zero stops them), ``now`` is the robot's clock [s] (sim time in a simulation)."""

    def __init__(self, send_speed: Callable[[float], None], now: Callable[[], float],
                 kept_events: int = 10) -> None:
        self._send = send_speed
        self._now = now
        self.meter = EpisodeMeter(kept_events)
        #: the last good odometry pose (x, y, yaw)
        self.pose: Pose2 | None = None
        self.clear: ClearWatch | None = None   # the running episode's clear stop
        self.pairs = TickPairs()               # input callbacks only
        self.drive: TickDrive | None = None    # the running episode's drive (lock)
        self.recording = False
        self._state_pitch = math.nan            # the latest controller state's finite pitch
        self.abort = threading.Event()          # stop the running episode
        # a stop is acknowledged only for an episode that has not yet been judged
        self.lock = threading.Lock()
        self._in_episode = False
        self._owner: Any = None                 # who runs the episode (a goal handle)
        self.abort_why: str | None = None       # why it was stopped (with abort)

    # ------------------------------------------------------------ inputs (any thread)

    def on_pose(self, stamp_ns: int, pose: Pose2) -> None:
        """A good odometry pose stamped ``stamp_ns``."""
        self.pose = pose
        watch = self.clear
        if watch is not None and self.recording:
            # the pose's own time: the speed over ground is measured between poses, and
            # their arrival times jitter by the transport's delays
            watch.on_distance(stamp_ns * 1e-9, self.meter.distance(pose[:2]))
        self.ticks(self.pairs.on_odom(stamp_ns, pose))

    def on_unsafe_event(self, event: dict) -> None:
        """An unsafe event the robot reported (counted only during an episode)."""
        if self.recording:
            self.meter.on_unsafe_event(event)

    def on_state(self, stamp_ns: int, pitch: float, policy_ran: bool, shielded: bool,
                 saturated: bool, front: float, rear: float) -> None:
        """A controller state stamped ``stamp_ns``: whether the policy decided the command
        (``policy_ran``) or the tilt shield is latched (``shielded``, which stops the
        episode)."""
        now = stamp_ns * 1e-9   # the state's own time (lock-step: its tick)
        if math.isfinite(pitch):
            self._state_pitch = pitch
        if self.recording:
            if shielded:
                seen = f"{math.degrees(pitch):+.1f} deg" if math.isfinite(pitch) else "unknown"
                reason = (f"the controller's tilt shield latched {now - self.meter.t0:.2f} "
                          f"s into the episode (pitch {seen}; its reason on /diagnostics)")
                if self.meter.on_shield(reason, now):
                    self.stop(shield_abort_reason(reason))
            self.meter.on_pitch(pitch)  # a non-finite pitch is not kept
            self.meter.on_saturation(1.0 if saturated else 0.0, policy_ran=policy_ran,
                                     time=now)
            watch = self.clear
            if watch is not None:   # a non-finite value is not steady driving
                watch.on_state(now, pitch, front, rear, policy_ran)
        self.ticks(self.pairs.on_state(stamp_ns))

    def ticks(self, ticks: Sequence[tuple[int, Pose2]]) -> None:
        """The running drive decides each tick (odometry and state paired); the answer
        goes out at once (lock-step: the simulation waits for it)."""
        for stamp, pose in ticks:
            with self.lock:
                drive = self.drive
                if drive is None or self.abort.is_set():
                    return
                started = drive.start is not None
                speed = drive.on_tick(stamp, pose)
                if speed is None:
                    continue
                if not started:   # the start tick: measured from here
                    self.meter.start(pose, time=stamp * 1e-9)
                    # the start tick's state is not recorded (it came before the start):
                    # its pitch is the first feedback's, which so has no NaN
                    self.meter.on_pitch(self._state_pitch)
                    self.clear = drive.clear
                    self.recording = True
                elif drive.end is not None:
                    self.recording = False
                self._send(speed)

    @property
    def running(self) -> bool:
        """Whether an episode runs (from :meth:`run`'s start until it is judged)."""
        return self._in_episode

    def stop(self, why: str, owner: Any = None) -> bool:
        """Stop the running episode (only if ``owner`` runs it, when given): the rover
        stops at once, the episode is recorded as aborted ``why``. False if there is no
        such episode (a stop is acknowledged only for one not yet judged)."""
        with self.lock:
            if not self._in_episode or (owner is not None and owner is not self._owner):
                return False
            if not self.abort.is_set():
                self.abort_why = why
                self.abort.set()
        return True

    # ------------------------------------------------------------ the episode

    def run(self, learner: Learner, speed: float, duration: float,
            settings: EpisodeSettings, hooks: EpisodeHooks, owner: Any = None
            ) -> EpisodeOutcome:
        """One episode of the bound candidate at ``speed`` for ``duration`` [s]: refused
        before the rover moves, or driven, judged and recorded in ``learner``."""
        with self.lock:
            self.abort.clear()   # a stop from an earlier episode must not cut this one
            self._in_episode, self._owner = True, owner
        try:
            return self._run(learner, speed, duration, settings, hooks, owner)
        finally:
            with self.lock:
                self.recording = self._in_episode = False
                self._owner = None
                self.clear = None
                self.drive = None

    def _run(self, learner: Learner, speed: float, duration: float,
             settings: EpisodeSettings, hooks: EpisodeHooks, owner: Any) -> EpisodeOutcome:
        active, changes = hooks.bound()
        if active is None:
            return EpisodeOutcome(False, "no active certified policy")
        try:
            learner.check_candidate(active)
        except ValueError as exc:
            return EpisodeOutcome(False, f"episode refused: {exc}")
        start_ns = self._now_ns()
        if hooks.reset is not None:
            placed = hooks.reset()
            if isinstance(placed, str):
                return EpisodeOutcome(False, placed)
            # from the reset's own time: lock-step's settle time runs from it at once, so
            # this clock may already be later (a busy machine); zero: unknown
            start_ns = ((placed if placed > 0 else self._now_ns())
                        + round(settings.reset_settle_time * 1e9))
            self._sleep_until(start_ns * 1e-9, hooks.ok)
        if hooks.cancelled():   # cancelled before the cancel path saw it
            self.stop(CANCELLED, owner)
        if self.abort.is_set():
            return EpisodeOutcome(False, f"episode aborted before the rover moved "
                                         f"({self.abort_why}); nothing recorded")
        drive = TickDrive(start_ns, speed, round(duration * 1e9),
                          ClearWatch(settings.clear, speed),
                          max_gap_ns=round(settings.max_tick_gap * 1e9))
        with self.lock:
            self.drive = drive
            last = self.pairs.last   # the robot may stand at the start tick already
        if last is not None:
            self.ticks([last])
        stalled = self._wait_for_end(drive, settings.tick_timeout, hooks, owner)
        with self.lock:
            self.drive = None
            self.recording = self._in_episode = False
            operator = self.abort_why if self.abort.is_set() else None
            end_tick = drive.end
        if end_tick is None:
            self._send(0.0)
        end = end_tick.stamp_ns * 1e-9 if end_tick is not None else self._now()
        clear = end_tick.clear if end_tick is not None else None
        aborted = self._abort_reason(operator or stalled, end_tick is None,
                                     hooks.bound()[1] != changes)
        if aborted is None and end_tick is not None:
            aborted = end_tick.aborted      # the robot's clock jumped
        if drive.start is None:
            aborted = aborted or "the drive did not start"
        end_xy = end_tick.pose[:2] if end_tick is not None else self.pose
        try:
            if drive.start is None or end_xy is None:
                raise ValueError("the drive did not start")
            m = self.meter.finish(end_xy[:2], speed, duration, clear)
        except ValueError as exc:
            m, aborted = None, aborted or f"odometry: {exc}"
        if aborted is None:
            aborted = self.meter.abort_reason(end, settings.max_safe_pose_time)
        return record_real_episode(learner, active.id, active.omega, m, aborted)

    def _wait_for_end(self, drive: TickDrive, tick_timeout: float, hooks: EpisodeHooks,
                      owner: Any) -> str | None:
        """Wait while the ticks drive; feedback every FEEDBACK_PERIOD. Why the episode
        stalled (no tick for ``tick_timeout`` wall seconds, 0: never), else None."""
        next_feedback = quiet_since = time.monotonic()
        next_warn = quiet_since + TICK_LOG_PERIOD
        seen = drive.last_tick
        stalled = None
        while (drive.end is None and hooks.ok() and not self.abort.is_set()
               and stalled is None):
            if drive.start is not None and time.monotonic() >= next_feedback:
                next_feedback = time.monotonic() + FEEDBACK_PERIOD
                pose = self.pose
                # the time of the last tick, the robot's own: a tick at the duration ends
                # the drive, so feedback never reads past it however late ticks come
                elapsed = (drive.last_tick - drive.start[0]) * 1e-9
                hooks.feedback(min(max(elapsed, 0.0), drive.duration_ns * 1e-9),
                               self.meter.distance(pose[:2]) if pose is not None else 0.0,
                               self.meter.pitch)
            if hooks.cancelled():
                self.stop(CANCELLED, owner)
            quiet = time.monotonic() - quiet_since
            if drive.last_tick != seen:
                seen, quiet_since = drive.last_tick, time.monotonic()
            elif 0 < tick_timeout <= quiet:
                stalled = (f"no tick (odometry with a controller state) for {quiet:.0f} "
                           f"s of wall time (tick_timeout {tick_timeout:g} s)"
                           + ("" if drive.start is not None else
                              ": the drive did not start"))
            elif quiet > TICK_LOG_PERIOD and time.monotonic() >= next_warn:
                next_warn = time.monotonic() + TICK_LOG_PERIOD
                hooks.warn(f"no tick (odometry with a controller state) for {quiet:.0f} s "
                           f"of wall time: the episode waits (abort_episode or a cancel "
                           f"stops it)")
            self.abort.wait(0.02)
        return stalled

    @staticmethod
    def _abort_reason(operator: str | None, cut_short: bool,
                      binding_changed: bool) -> str | None:
        """Why the episode that just ended does not count (before its measurement)."""
        if operator is not None:
            return operator
        if cut_short:
            return "interrupted: the node shut down during the episode"
        if binding_changed:
            return "the certified policy was not the active one throughout (see the log)"
        return None

    def _now_ns(self) -> int:
        return round(self._now() * 1e9)

    def _sleep_until(self, end: float, ok: Callable[[], bool]) -> None:
        """Sleep until ``end`` on the robot's clock; ends early on a stop."""
        while self._now() < end and ok():
            if self.abort.wait(0.005):
                return
