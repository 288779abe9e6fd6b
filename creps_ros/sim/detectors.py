"""Unsafe-event detectors of the cautious simulator (paper section IV-A c): tip-over, hard
hit (deceleration), contact of the delicate part, and flipper-body self-collision.

Each detector is fed every physics step and keeps the *first* event and the peak value of
its signal, so a verdict can be reported with its margin."""

from __future__ import annotations

import math
from dataclasses import dataclass

from creps_ros.common.rotations import tilt_of


@dataclass(frozen=True)
class UnsafeEvent:
    """First unsafe event of a rollout: time [s], cause, and the signal value that fired."""

    time: float
    cause: str
    value: float


class HardHitDetector:
    """Magnitude of the base velocity change over a sliding window, divided by the window
    [m/s^2]: a smoothed acceleration that ignores single-step contact spikes (a 10 ms window
    is too spiky) but still sees a slam lasting a few tens of milliseconds."""

    def __init__(self, window_steps: int, dt: float) -> None:
        self.n = max(1, int(window_steps))
        self.span = self.n * dt
        # A plain list of tuples: called every physics step, where numpy's per-call
        # overhead on 3-vectors cost more than the arithmetic (same IEEE operations).
        self._buf: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * (self.n + 1)
        self._count = 0

    def reset(self) -> None:
        self._count = 0

    def update(self, velocity: tuple[float, float, float]) -> float:
        """Add the velocity of this step; returns the current windowed acceleration."""
        size = self.n + 1
        i = self._count % size
        self._buf[i] = velocity
        self._count += 1
        if self._count <= self.n:
            return 0.0
        ox, oy, oz = self._buf[self._count % size]
        dx, dy, dz = velocity[0] - ox, velocity[1] - oy, velocity[2] - oz
        return math.sqrt(dx * dx + dy * dy + dz * dz) / self.span


#: angle between the body up axis and world up [rad]; > pi/2 means upside down (the one
#: formula, shared with the controller's tilt shield)
tilt_from_quaternion = tilt_of


class EventLog:
    """Keeps the first unsafe event and the peak of every monitored signal."""

    def __init__(self) -> None:
        self.first: UnsafeEvent | None = None
        self.peaks: dict[str, float] = {}

    def observe(self, name: str, value: float) -> None:
        if value > self.peaks.get(name, -math.inf):
            self.peaks[name] = value

    def fire(self, time: float, cause: str, value: float) -> None:
        if self.first is None:
            self.first = UnsafeEvent(float(time), cause, float(value))
