"""Driving one episode tick by tick: the learner's decisions as a function of the robot's
stamps, not of when its thread happens to look.

A tick is a time at which the learner knows both where the robot is (odometry stamped at
that time) and what the controller did (a controller state stamped at or after it):
:class:`TickPairs` pairs the two streams, which come on different topics in either order.
:class:`TickDrive` decides at every tick what the tracks are told: nothing before the start
time, then the episode's speed, and zero at the first tick at or after the start plus the
duration, or at the first tick at which the clear stop holds
(:class:`~creps_ros.learning.clear.ClearWatch`); a jump of the robot's clock between two
ticks of a running drive (``max_gap_ns``) ends it as aborted. The learner answers every tick of an
episode with a ``cmd_vel``; in ``sim_rover``'s lock-step mode the simulation waits for that
answer, so the start, the stop and the clear decision land on the same ticks on an idle and
on a busy machine. On a real robot the same rule sends a command per tick (the controller's
state rate).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from creps_ros.learning.clear import ClearWatch

__all__ = ["DriveEnd", "TickDrive", "TickPairs"]

Pose2 = tuple[float, float, float]   # x, y, yaw


class TickPairs:
    """Odometry and controller states paired by stamp (nanoseconds)."""

    def __init__(self) -> None:
        self._odom: deque[tuple[int, Pose2]] = deque()
        self._odom_seen = -1
        self._state_seen = -1
        #: the last tick handed out
        self.last: tuple[int, Pose2] | None = None

    def on_odom(self, stamp_ns: int, pose: Pose2) -> list[tuple[int, Pose2]]:
        if stamp_ns < self._odom_seen:
            # one driver's poses come in order: an older one means the robot's clock went
            # back. Pairing starts again on the new clock, and the pose goes out as a tick
            # at once, so a running drive sees the step (TickDrive decides: a jump ends it)
            self._odom.clear()
            self._odom_seen, self._state_seen = stamp_ns, -1
            return [(stamp_ns, pose)]
        self._odom_seen = stamp_ns
        self._odom.append((stamp_ns, pose))
        return self._ready()

    def on_state(self, stamp_ns: int) -> list[tuple[int, Pose2]]:
        self._state_seen = max(self._state_seen, stamp_ns)
        return self._ready()

    def _ready(self) -> list[tuple[int, Pose2]]:
        out = []
        while self._odom and self._odom[0][0] <= self._state_seen:
            self.last = self._odom.popleft()
            out.append(self.last)
        return out


@dataclass(frozen=True)
class DriveEnd:
    """Where an episode's drive ended: the tick [ns], the pose there, for a clear stop
    (measured speed [m/s], time left [s]), and why the episode does not count if its
    clock jumped (None: it ended as the rules say)."""

    stamp_ns: int
    pose: Pose2
    clear: tuple[float, float] | None
    aborted: str | None = None


class TickDrive:
    """One episode's drive (see the module docstring); ``start_ns``: the earliest tick it
    may start at."""

    def __init__(self, start_ns: int, speed: float, duration_ns: int,
                 clear: ClearWatch, max_gap_ns: int = 0) -> None:
        self.start_ns = int(start_ns)
        #: once driving, two ticks further apart than this on the robot's clock [ns] (or a
        #: tick this much older than the last) mean the clock jumped: the drive ends,
        #: aborted (0: no check)
        self.max_gap_ns = int(max_gap_ns)
        self.speed = float(speed)
        self.duration_ns = int(duration_ns)
        self.clear = clear
        #: the start tick [ns] and pose (None: not started)
        self.start: tuple[int, Pose2] | None = None
        self.end: DriveEnd | None = None
        self._last = -1

    @property
    def last_tick(self) -> int:
        """The last tick seen [ns] (-1: none)."""
        return self._last

    @property
    def driving(self) -> bool:
        return self.start is not None and self.end is None

    def on_tick(self, stamp_ns: int, pose: Pose2) -> float | None:
        """The speed to command for this tick (None: none, the episode has not started or
        is over)."""
        if self.end is not None:
            return None
        gap = stamp_ns - self._last
        if self.start is not None and self.max_gap_ns > 0 and (
                gap > self.max_gap_ns or -gap > self.max_gap_ns):
            what = "forward" if gap > 0 else "back"
            self.end = DriveEnd(self._last, pose, None, (
                f"the robot's clock jumped {what} {abs(gap) * 1e-9:.3f} s between two ticks "
                f"(max_tick_gap {self.max_gap_ns * 1e-9:g} s): the episode's times do not "
                f"measure it"))
            return 0.0
        if stamp_ns <= self._last:
            return None
        self._last = stamp_ns
        if self.start is None:
            if stamp_ns < self.start_ns:
                return None
            self.start = (stamp_ns, pose)
            return self.speed
        t_end = self.start[0] + self.duration_ns
        if stamp_ns >= t_end:
            self.end = DriveEnd(stamp_ns, pose, None)
            return 0.0
        crossed = self.clear.clear(stamp_ns * 1e-9)
        if crossed is not None:
            self.end = DriveEnd(stamp_ns, pose, (crossed, (t_end - stamp_ns) * 1e-9))
            return 0.0
        return self.speed
