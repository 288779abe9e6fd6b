"""The flipper controller's inputs in lock-step with the simulated robot (no ROS).

In ``sim_rover``'s lock-step mode (:mod:`creps_ros.sim.lockstep`) every sensor message of a
tick carries the tick's exact time, and the simulation waits for the controller's answer to
each tick. The answer must then be a function of simulated time only, whatever the order in
which the transport delivers the tick's messages and however long the process takes:

* the IMU sample of tick ``t`` is answered once the odometry of ``t`` is in (the two come
  on different topics, in either order);
* a scan is inserted into the map before the first answer to a *later* tick, at the
  odometry pose of its own tick (the loop's pose then): a perception latency of one tick at
  most, and a scan delivered after the IMU of its own tick changes nothing;
* every input's time is its stamp, so the watchdog's ages are ages in simulated time;
* the terrain map answers before the step (the in-process map: a map process answers
  asynchronously, i.e. at a wall-clock moment);
* a message stamped at or before a tick already answered is a duplicate (the simulation
  sends a tick again when its answer is late) and is ignored.

:class:`LockstepFeed` applies this order to a :class:`FlipperLoop` and returns the outputs
of the ticks it completed; the node publishes them stamped with their tick.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from creps_ros.control.flipper_loop import ControlOutput, FlipperLoop

__all__ = ["LockstepFeed", "TickOutput"]


@dataclass(frozen=True)
class TickOutput:
    """The answer to one tick: its stamp [ns] and the loop's output."""

    stamp_ns: int
    output: ControlOutput


class LockstepFeed:
    """Feeds ``loop`` in stamp order (see the module docstring). ``problems`` collects
    refused inputs (the node logs them)."""

    def __init__(self, loop: FlipperLoop) -> None:
        self.loop = loop
        self._imu: deque[tuple[int, tuple[float, float, float, float]]] = deque()
        self._odom: deque[tuple[int, tuple, tuple]] = deque()
        self._scans: deque[tuple[int, np.ndarray]] = deque()
        self._answered = -1                 # stamp of the last tick answered [ns]
        self._odom_seen = -1
        self._scan_seen = -1
        self.problems: list[str] = []

    def on_imu(self, stamp_ns: int, quaternion_xyzw: tuple) -> list[TickOutput]:
        if stamp_ns > self._answered and all(s != stamp_ns for s, _ in self._imu):
            self._imu.append((stamp_ns, tuple(quaternion_xyzw)))
        return self._advance()

    def on_odom(self, stamp_ns: int, position: tuple, quaternion_xyzw: tuple
                ) -> list[TickOutput]:
        if stamp_ns > max(self._answered, self._odom_seen):
            self._odom_seen = stamp_ns
            self._odom.append((stamp_ns, tuple(position), tuple(quaternion_xyzw)))
        return self._advance()

    def on_points(self, stamp_ns: int, points: np.ndarray) -> list[TickOutput]:
        if stamp_ns > self._scan_seen and stamp_ns >= self._answered:
            self._scan_seen = stamp_ns
            self._scans.append((stamp_ns, points))
        return self._advance()

    def _advance(self) -> list[TickOutput]:
        out = []
        while self._imu:
            t, quat = self._imu[0]
            odom = next((o for o in self._odom if o[0] == t), None)
            if odom is None:
                if self._odom and self._odom[-1][0] > t:   # that tick's odometry was lost
                    self._imu.popleft()
                    self.problems.append(f"no odometry stamped {t * 1e-9:.3f} s: its IMU "
                                         f"sample is not answered")
                    continue
                break
            self._imu.popleft()
            while self._scans and self._scans[0][0] < t:
                s, pts = self._scans.popleft()
                self._insert(s, pts)
            while self._odom and self._odom[0][0] <= t:
                s, position, q = self._odom.popleft()
                self.loop.on_odom(s * 1e-9, position, q)
            now = t * 1e-9
            refused = self.loop.on_imu(now, quat)
            if refused is not None:
                self.problems.append(refused)
            self._answered = t
            out.append(TickOutput(t, self.loop.step(now)))
        return out

    def _insert(self, stamp_ns: int, points: np.ndarray) -> None:
        try:
            self.loop.on_points(stamp_ns * 1e-9, points)   # non-finite points: the node counts
        except ValueError as exc:
            self.problems.append(f"scan not inserted into the terrain map: {exc}")

    def take_problems(self) -> list[str]:
        problems, self.problems = self.problems, []
        return problems
