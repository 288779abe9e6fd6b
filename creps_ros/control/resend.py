"""When the flipper controller's watchdog must re-send a command (no ROS, no clock reads).

The controller promises a command at least once per ``period`` (``rate_hz``), whether the
IMU drives the commands or not. The watchdog timer used to tick once per period and send
when the time since the last command, *measured*, was at least a period (less 0.1 %);
a tick that woke a little earlier relative to its predecessor than the last command had
(jitter of a few hundred microseconds) skipped, and the next command came a period later:
34.8 commands/s at ``rate_hz`` 50.

:class:`ResendSchedule` counts timer ticks instead of comparing measured times. The
timer ticks ``ticks_per_period`` times per period; rcl keeps its ticks on a fixed grid
(a late tick does not shift the next one), so counting them is immune to wake-up jitter.
Any command (IMU-driven or the watchdog's own) resets the count, and a tick sends once
``ticks_per_period`` ticks have passed without a command:

* no IMU: a command on every ``ticks_per_period``-th tick, exactly ``rate_hz``;
* an IMU-driven command at any time between two ticks is followed by the next command
  at most ``ticks_per_period`` ticks later, i.e. within one period;
* a fast IMU (faster than a tick) resets the count before it ever reaches the limit: the
  watchdog sends nothing extra.

With one tick per period every tick would have to send (a skipped tick means a gap of
up to two periods), adding a command per period to the IMU's; two ticks per period
avoid that at the cost of a timer callback that only counts. As a backstop against
ticks the executor lost (rcl drops ticks that are more than a period late, e.g. after
the command thread waited for the GIL), a tick also sends when the *measured* time
since the last command has reached a period: measuring can only add commands here,
never skip one.

One instance per command thread: all methods are called from that thread only.
"""

from __future__ import annotations

#: watchdog timer ticks per re-send period (see the module docstring)
TICKS_PER_PERIOD = 2


class ResendSchedule:
    """Tick counting for "a command at least once per ``period``" (module docstring)."""

    def __init__(self, period: float, ticks_per_period: int = TICKS_PER_PERIOD) -> None:
        if not period > 0.0:
            raise ValueError("period must be > 0")
        if ticks_per_period < 1:
            raise ValueError("ticks_per_period must be >= 1")
        self.period = float(period)
        self.ticks_per_period = int(ticks_per_period)
        self._ticks = 0
        self._last_sent: float | None = None

    @property
    def tick_period(self) -> float:
        """Seconds between two timer ticks."""
        return self.period / self.ticks_per_period

    def set_period(self, period: float) -> None:
        """A new period (``rate_hz`` changed); the tick count goes on."""
        if not period > 0.0:
            raise ValueError("period must be > 0")
        self.period = float(period)

    def sent(self, now: float) -> None:
        """A command went out at ``now`` (any clock that always advances)."""
        self._ticks = 0
        self._last_sent = now

    def tick(self, now: float) -> bool:
        """A timer tick at ``now``: whether the watchdog must send a command now (the
        caller then sends it and calls :meth:`sent`)."""
        self._ticks += 1
        if self._ticks >= self.ticks_per_period:
            return True
        last = self._last_sent
        return last is None or now - last >= self.period


__all__ = ["ResendSchedule", "TICKS_PER_PERIOD"]
