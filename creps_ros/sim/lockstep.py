"""Lock-step time for the embedded robot: simulated time advances only once the graph has
answered the last tick, so an outcome is a function of the seed, not of the machine's load.

With a wall-clock timer (the free-running mode) the controller's latency in simulated time
is its wall-clock latency times the real-time factor reached, and the learner's start, stop
and clear decisions land on whatever tick its thread happened to see: the same seed gives
other rewards on a busy machine. :class:`Lockstep` is the tick protocol ``sim_rover`` runs
instead (no ROS here; the node converts messages and calls it):

* every control step is a tick ``k`` at simulated time ``k * control_dt`` (integer
  nanoseconds, so every stamp is exact); the sensors of a tick go out together;
* the next step waits for the controller's answer to the tick (its ``~/state`` stamped
  with the tick's time, carrying the command); the command is applied ``latency_ticks``
  steps later: a modelled sensor-to-actuation latency instead of an accidental one;
* while a drive command is in force the next step also waits for the driver's next
  ``cmd_vel`` (the learner answers every tick of an episode); a zero speed holds simulated
  time (nothing happens until the next reset or drive command);
* after a reset time runs ``settle_ticks`` steps for the robot to settle (the learner waits
  the same time after a reset) and then holds until the first drive command.

Nothing here waits on a wall clock: a missing answer stalls the simulation (the node logs
what it waits for after a grace period) and never changes what happens next.
"""

from __future__ import annotations

import math
from collections import deque
from enum import StrEnum

__all__ = ["Lockstep", "Phase"]


class Phase(StrEnum):
    """What the next step waits for besides the controller."""

    #: after a reset: time runs for the settle time, no driver needed
    SETTLING = "settling"
    #: settled: holds until a drive command comes
    WAIT_DRIVE = "waiting for a drive command"
    #: a drive command in force: each step waits for the driver's next command
    DRIVING = "driving"
    #: stopped by a zero drive command: holds until a reset or a drive command
    HELD = "held"


class Lockstep:
    """The lock-step tick protocol of one simulated robot (see the module docstring).

    ``tick_ns``: simulated nanoseconds per tick (the control step); ``settle_ticks``: steps
    after a reset before time holds for a drive command; ``latency_ticks``: steps between a
    tick and the step in which the controller's answer to it is applied.
    """

    def __init__(self, tick_ns: int, settle_ticks: int, latency_ticks: int) -> None:
        if tick_ns <= 0 or settle_ticks < 1 or latency_ticks < 0:
            raise ValueError("need tick_ns > 0, settle_ticks >= 1, latency_ticks >= 0")
        self.tick_ns = int(tick_ns)
        self.settle_ticks = int(settle_ticks)
        self.latency_ticks = int(latency_ticks)
        #: the tick whose sensors went out last (-1: none yet)
        self.tick = -1
        #: ticks since the last reset (the sensors' schedule counts from it)
        self.since_reset = 0
        self.phase = Phase.SETTLING
        self._settle_left = self.settle_ticks
        self._answered = True                 # the controller answered the last tick
        self._driver_answered = True          # the driver answered the last tick
        self._commands: deque[tuple[float, float]] = deque()

    # ----------------------------------------------------------------- time

    @property
    def stamp_ns(self) -> int:
        """Simulated time of the last tick [ns]."""
        return max(self.tick, 0) * self.tick_ns

    def missing(self) -> list[str]:
        """What the next step waits for (empty: it may run)."""
        waits = []
        if not self._answered:
            waits.append(f"the controller's answer to tick {self.tick}")
        if self.phase is Phase.DRIVING and not self._driver_answered:
            waits.append(f"the driver's cmd_vel for tick {self.tick}")
        if self.phase in (Phase.WAIT_DRIVE, Phase.HELD):
            waits.append(self.phase.value)
        return waits

    @property
    def stalled_on_answer(self) -> bool:
        """Waiting for an answer that should come by itself (not a hold): worth a log when
        it takes long."""
        return not self._answered or (self.phase is Phase.DRIVING and not self._driver_answered)

    def can_step(self) -> bool:
        return not self.missing()

    def step(self) -> tuple[float, float] | None:
        """Advance one tick (call only when :meth:`can_step`); returns the flipper
        command to apply during this step (None: keep the current one). The caller steps
        the physics, then publishes the tick's sensors (:attr:`stamp_ns`)."""
        self.tick += 1
        self.since_reset += 1
        self._answered = False
        if self.phase is Phase.DRIVING:
            self._driver_answered = False
        elif self.phase is Phase.SETTLING:
            self._settle_left -= 1
            if self._settle_left <= 0:
                self.phase = Phase.WAIT_DRIVE
        apply = None
        while len(self._commands) > self.latency_ticks:
            apply = self._commands.popleft()
        return apply

    def first_tick(self) -> None:
        """Tick 0 (the robot as placed at start-up): its sensors go out, the controller
        must answer it."""
        self.tick = 0
        self._answered = False

    # ----------------------------------------------------------------- inputs

    def on_answer(self, stamp_ns: int, front: float, rear: float) -> bool:
        """The controller's answer stamped ``stamp_ns`` with its command; True if it is the
        answer to the last tick (a duplicate or an older one is ignored)."""
        if self._answered or stamp_ns != self.stamp_ns:
            return False
        self._answered = True
        self._commands.append((float(front), float(rear)))
        return True

    def on_drive(self, speed: float) -> str | None:
        """A drive command (track speed [m/s]); returns a warning for one that came when
        none was expected (during the settle time after a reset)."""
        moving = math.isfinite(speed) and speed != 0.0
        if self.phase is Phase.SETTLING:
            if moving:
                return ("drive command during the settle time after a reset: the driver "
                        "must wait settle_time after a reset (lock-step stays exact only "
                        "then)")
            return None
        self._driver_answered = True
        self.phase = Phase.DRIVING if moving else Phase.HELD
        return None

    def on_reset(self) -> None:
        """The robot was placed again: the settle time runs from the next step."""
        self.phase = Phase.SETTLING
        self._settle_left = self.settle_ticks
        self._driver_answered = True
        self.since_reset = 0
