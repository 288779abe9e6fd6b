"""The flipper controller's terrain map, in-process or in a child process (no ROS).

octomap's ``insertPointCloud`` holds the GIL for its whole run (~3 ms for a
1200-point scan, ~20 ms for 10k points) and the height query after it ~1.4 ms, so
in the controller's process an IMU message arriving meanwhile waits for it. Two
interchangeable backends of :class:`MapBackend` serve :class:`FlipperLoop`:

* :class:`LocalMap`: the :class:`TerrainMap` in the caller's thread; every call
  answers before it returns (unit tests, the simulator, ``map_process: false``);
* :class:`MapWorker`: the same ``TerrainMap`` (same :class:`TerrainMapConfig`,
  same code, hence bit-identical answers) in a child process: a fresh
  interpreter, as multiprocessing's ``spawn`` start method makes (DDS and
  PyBullet libraries do not survive ``fork``), started with
  :mod:`subprocess` and talking over a socket pair wrapped in
  :class:`multiprocessing.connection.Connection`, because ``spawn`` itself
  re-imports the parent's ``__main__`` in the child (the whole node with rclpy;
  and a script without a ``__main__`` guard cannot start it at all) and adds a
  resource-tracker process. Calls only queue a request and return; one parent
  thread sends the requests and waits for the answers (blocking on the socket
  releases the GIL), so the process's other threads only ever wait for its few
  microseconds of Python. A scan's points go as one raw buffer (``send_bytes``
  of the array's memory: no pickle, no copy on this side).

MapWorker protocol: at most one request is in flight. Pending requests are a
reset flag, a bounded FIFO of scans (``max_pending``; when full the *oldest*
unsent scan is dropped and counted in :attr:`MapWorker.dropped_scans`) and the
latest height query (an older one is superseded, not counted: only the newest
pose matters; a scan supersedes it because each scan is followed by a query at
the pose of that scan). Order: reset, scans, query. A reset discards everything
pending and bumps an epoch; answers to requests made before it are ignored.

A child that dies (or stalls beyond ``stall_timeout``) is logged, reported by
:meth:`MapWorker.fault` (so the loop holds the safe pose) and restarted with an
empty map, at most ``max_restarts`` times per ``restart_window`` seconds; the
fault clears with the new child's first answer. Any other exception in the
worker thread while handing a request over or taking its answer counts as the
same fault: the child is killed (the protocol state is unknown) and restarted
within the same budget, so no request can stop the thread and leave the map
silently stale. The child exits by itself when the parent's end of the socket
closes (parent killed), ignores SIGINT (a Ctrl-C on the terminal reaches the
whole process group; the parent decides) and is stopped by :meth:`MapWorker.close`.

Threads: :meth:`insert_scan`, :meth:`query`, :meth:`reset` and :meth:`close` from
one thread (the node's main thread); :meth:`latest` and :meth:`fault` from any
thread. The hand-over is by single attributes holding immutable values, each
with one writer thread (``_answer``/``_fault``: the worker thread; ``_epoch``:
the caller of :meth:`reset`); the pending requests are under a condition
variable that only those two threads take.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Protocol

import numpy as np

from creps_ros.perception.frames import Pose
from creps_ros.perception.terrain_map import (
    HeightQuery,
    InsertStats,
    TerrainMap,
    TerrainMapConfig,
)

_log = logging.getLogger(__name__)

#: at most one log line per this many seconds for failed requests [s]
ERROR_LOG_PERIOD = 5.0

#: reason reported while the map process is down (the loop holds the safe pose)
DIED = "terrain map process died"


@dataclass(frozen=True)
class MapAnswer:
    """A height query's result with where and when it was asked.

    ``pose``: the base pose queried; ``requested_at``: the caller's clock when the
    query (or the scan it followed) was handed over; ``scan_time``: the hand-over
    time of the newest scan that inserted points into the map when it answered (None:
    none since the last reset), so a consumer can tell a map that stopped taking scans
    (or gets only scans whose points all fall outside its box).
    """

    height: HeightQuery
    pose: Pose
    requested_at: float
    scan_time: float | None
    epoch: int = 0


class MapBackend(Protocol):
    """What :class:`~creps_ros.control.flipper_loop.FlipperLoop` needs from a terrain map."""

    def insert_scan(self, now: float, points_sensor: np.ndarray, sensor_pose: Pose,
                    query_pose: Pose, reference_z: float) -> int:
        """Insert a scan (sensor frame) then query at ``query_pose``; returns the number
        of non-finite points (dropped, never inserted)."""
        ...

    def query(self, now: float, pose: Pose, reference_z: float) -> None:
        """Query the height ahead of ``pose`` (answer via :meth:`latest`)."""
        ...

    def reset(self) -> None:
        """Forget the map and any answer."""
        ...

    def latest(self) -> MapAnswer | None:
        """The newest answer since the last reset, or None."""
        ...

    def fault(self) -> str | None:
        """Why the map cannot answer at all (process died), or None."""
        ...

    def close(self) -> None:
        """Release the map (stop the child process)."""
        ...


def count_nonfinite(points: np.ndarray) -> int:
    """Rows with a NaN or inf: the points :meth:`TerrainMap.insert_scan` drops as non-finite
    (a finite sensor point stays finite under a finite pose)."""
    return int(points.shape[0] - np.count_nonzero(np.isfinite(points).all(axis=1)))


class LocalMap:
    """:class:`TerrainMap` in the caller's thread: every call answers before it returns."""

    def __init__(self, config: TerrainMapConfig) -> None:
        self.terrain = TerrainMap(config)
        self._answer: MapAnswer | None = None
        self._scan_time: float | None = None
        self.dropped_scans = 0

    def insert_scan(self, now: float, points_sensor: np.ndarray, sensor_pose: Pose,
                    query_pose: Pose, reference_z: float) -> int:
        """Insert and query now (see :class:`MapBackend`)."""
        stats = self.terrain.insert_scan_sensor_frame(points_sensor, sensor_pose)
        if stats.n_inserted:                 # a scan that put nothing in is no fresh map
            self._scan_time = now
        self.query(now, query_pose, reference_z)
        return stats.n_nonfinite

    def query(self, now: float, pose: Pose, reference_z: float) -> None:
        """Query now (see :class:`MapBackend`)."""
        h = self.terrain.height_ahead(pose, reference_z=reference_z)
        self._answer = MapAnswer(h, pose, now, self._scan_time)

    def reset(self) -> None:
        """Clear the map and the answer."""
        self.terrain.reset()
        self._answer = None
        self._scan_time = None

    def latest(self) -> MapAnswer | None:
        """The last answer (None after a reset)."""
        return self._answer

    def fault(self) -> str | None:
        """Never: the map is in this process."""
        return None

    def close(self) -> None:
        """Nothing to release."""


# ------------------------------------------------------------------ child process

#: the child's command line (``python -c``): a fresh interpreter, as multiprocessing's
#: ``spawn`` gives, but without re-importing the parent's ``__main__`` (rclpy and all)
_CHILD_COMMAND = "import sys; from creps_ros.control.map_worker import child_main; " \
                 "child_main(int(sys.argv[1]))"
#: the directory holding the ``creps_ros`` package, put first on the child's PYTHONPATH
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])


def child_main(fd: int) -> None:
    """The map process: answer requests until told to stop or the parent's end closes.

    The first message on the socket ``fd`` is the :class:`TerrainMapConfig`.

    Requests are pickled tuples; a scan's points follow as one raw buffer
    (``send_bytes``), so a 10k-point scan costs a memcpy, not a pickle.
    Replies: ``("ok", HeightQuery | None, InsertStats | None, scan_time)`` or
    ``("error", message)``.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(fd)
    try:
        config = conn.recv()
    except (EOFError, OSError):
        return
    tmap = TerrainMap(config)
    scan_time: float | None = None
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        kind = req[0]
        if kind == "stop":
            return
        try:
            if kind == "reset":
                tmap.reset()
                scan_time = None
                conn.send(("ok", None, None, None))
                continue
            stats = None
            if kind == "scan":
                _, dtype, shape, sensor_pose, query_pose, ref_z, t = req
                pts = np.frombuffer(conn.recv_bytes(), dtype=dtype).reshape(shape)
                stats = tmap.insert_scan_sensor_frame(pts, sensor_pose)
                if stats.n_inserted:         # a scan that put nothing in is no fresh map
                    scan_time = t
            else:  # "query"
                _, query_pose, ref_z = req
            h = tmap.height_ahead(query_pose, reference_z=ref_z)
            conn.send(("ok", h, stats, scan_time))
        except (EOFError, OSError):
            return
        except Exception as exc:  # a bad request must not kill the map; the parent logs it
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


@dataclass(frozen=True)
class _Scan:
    now: float
    points: np.ndarray
    sensor_pose: Pose
    query_pose: Pose
    reference_z: float
    epoch: int


@dataclass(frozen=True)
class _Query:
    now: float
    pose: Pose
    reference_z: float
    epoch: int


@dataclass(frozen=True)
class _Reset:
    epoch: int


class MapWorker:
    """:class:`TerrainMap` in a child process (see the module docstring).

    ``log_error`` gets the messages about a dead, stalled or failing child (from the
    worker thread); the default is this module's :mod:`logging` logger.
    """

    def __init__(self, config: TerrainMapConfig, *, max_pending: int = 1,
                 max_restarts: int = 5, restart_window: float = 60.0,
                 stall_timeout: float = 5.0, poll_period: float = 0.1,
                 log_error: Callable[[str], None] | None = None) -> None:
        if max_pending < 1:
            raise ValueError("max_pending must be >= 1")
        self.config = config
        self.max_restarts = int(max_restarts)
        self.restart_window = float(restart_window)
        self.stall_timeout = float(stall_timeout)
        self.poll_period = float(poll_period)
        self._log_error = log_error or _log.error
        self._last_error_log = -math.inf           # worker thread: rate limit of errors
        self._cond = threading.Condition()
        self._scans: collections.deque[_Scan] = collections.deque(maxlen=max_pending)
        self._query: _Query | None = None
        self._reset: _Reset | None = None
        self._closing = False
        self._epoch = 0                      # writer: caller of reset()
        self._answer: MapAnswer | None = None  # writer: worker thread
        self._fault: str | None = None       # writer: worker thread
        self._busy = False                   # a request taken and not yet answered
        self._restart_times: collections.deque[float] = collections.deque()
        #: counters (worker thread, except ``dropped_scans``: the caller's thread)
        self.dropped_scans = 0
        self.lost_scans = 0                  # in flight when the child died
        self.inserted_scans = 0
        self.restarts = 0
        self.errors = 0
        self.last_insert: InsertStats | None = None
        self._proc: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._start_child()
        self._thread = threading.Thread(target=self._run, name="terrain_map_worker",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ caller's thread

    @property
    def pid(self) -> int | None:
        """The current child's process id (changes on a restart)."""
        proc = self._proc
        return None if proc is None else proc.pid

    def insert_scan(self, now: float, points_sensor: np.ndarray, sensor_pose: Pose,
                    query_pose: Pose, reference_z: float) -> int:
        """Queue the scan (dropping the oldest unsent one if full) and its query."""
        pts = np.ascontiguousarray(points_sensor)
        if pts.dtype not in (np.float32, np.float64):
            pts = pts.astype(np.float64)
        scan = _Scan(now, pts, _pose(sensor_pose), _pose(query_pose), float(reference_z),
                     self._epoch)
        with self._cond:
            if len(self._scans) == self._scans.maxlen:
                self.dropped_scans += 1
            self._scans.append(scan)
            self._query = None               # superseded by the scan's own query
            self._cond.notify()
        return count_nonfinite(pts)

    def query(self, now: float, pose: Pose, reference_z: float) -> None:
        """Queue a height query, replacing a pending one."""
        with self._cond:
            self._query = _Query(now, _pose(pose), float(reference_z), self._epoch)
            self._cond.notify()

    def reset(self) -> None:
        """Clear the child's map; pending requests and answers to older ones are dropped."""
        with self._cond:
            self._epoch += 1
            self._scans.clear()
            self._query = None
            self._reset = _Reset(self._epoch)
            self._cond.notify()

    def latest(self) -> MapAnswer | None:
        """The newest answer since the last reset (None while the child is down)."""
        answer, epoch = self._answer, self._epoch
        return answer if answer is not None and answer.epoch == epoch else None

    def fault(self) -> str | None:
        """:data:`DIED` (with details) from a child's death until its successor answers."""
        return self._fault

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until every queued request is answered (tests, benchmarks)."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._busy or self._has_work():
                left = end - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def close(self, timeout: float = 2.0) -> None:
        """Stop the worker thread and the child (politely, then SIGTERM, then SIGKILL)."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout + 1.0)
        self._stop_child(timeout)

    # ------------------------------------------------------------ worker thread

    def _has_work(self) -> bool:
        return self._reset is not None or bool(self._scans) or self._query is not None

    def _take(self) -> _Scan | _Query | _Reset | None:
        if self._reset is not None:
            job, self._reset = self._reset, None
            return job
        if self._scans:
            return self._scans.popleft()
        job, self._query = self._query, None
        return job

    def _start_child(self) -> None:
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
        with theirs:
            proc = subprocess.Popen(
                [sys.executable, "-c", _CHILD_COMMAND, str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL)
        # a child that stops reading (stalled) makes a send fail after stall_timeout
        # instead of blocking the worker thread for good
        secs = max(self.stall_timeout, 0.001)
        ours.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO,
                        struct.pack("ll", int(secs), int((secs % 1.0) * 1e6)))
        # only the child holds its end now: the child's death is an EOF here
        conn = Connection(ours.detach())
        conn.send(self.config)
        self._proc, self._conn = proc, conn

    def _stop_child(self, timeout: float) -> None:
        proc, conn = self._proc, self._conn
        if proc is None:
            return
        if not self._thread.is_alive():      # else the thread may be writing to the socket
            try:
                conn.send(("stop",))
            except (OSError, ValueError):
                pass
        for stop in (None, proc.terminate, proc.kill):
            if stop is not None:
                stop()
            try:
                proc.wait(timeout)
                break
            except subprocess.TimeoutExpired:
                continue
        conn.close()
        self._proc = None

    def _run(self) -> None:
        """The worker thread: :meth:`_serve`; should even a restart fail, the map stays
        down with the fault set and logged (safe pose), never silently."""
        try:
            self._serve()
        except Exception as exc:
            self._answer = None
            self._fault = f"{DIED} (not restarted: worker thread failed with {exc!r})"
            self._log_error(f"{self._fault}. The height ahead stays unknown.")
            proc = self._proc
            if proc is not None and proc.poll() is None:
                proc.kill()

    def _serve(self) -> None:
        while True:
            with self._cond:
                self._busy = False
                self._cond.notify_all()      # wait_idle
                dead = False
                while not self._closing and not self._has_work():
                    self._cond.wait(self.poll_period)
                    if self._proc.poll() is not None:
                        dead = True
                        break
                if self._closing:
                    return
                job = None if dead else self._take()
                self._busy = job is not None
            if dead:
                if not self._child_died(None, f"exit code {self._proc.returncode}"):
                    return
                continue
            try:
                self._send(job)
                reply = self._receive()
                if reply is not None:
                    self._answered(job, reply)
            except (EOFError, OSError) as exc:
                if self._closing:
                    return
                # EOF: the child closed its end, i.e. it is exiting (crash): reap it first
                exited = _wait(self._proc, 0.2) if isinstance(exc, EOFError) \
                    else self._proc.poll()
                if exited is None:  # no answer, or a send timed out: stalled
                    self._proc.kill()
                    what = "no answer" if isinstance(exc, TimeoutError) else "send timed out"
                    exc = EOFError(f"stalled for more than {self.stall_timeout:g} s ({what}), "
                                   f"killed")
                why = f"exit code {_wait(self._proc, 0.5)}" + (f", {exc}" if str(exc) else "")
                if not self._child_died(job, why):
                    return
                continue
            except Exception as exc:         # a request or reply the thread cannot handle
                if self._closing:
                    return
                self._proc.kill()
                if not self._child_died(job, f"worker thread error {exc!r}; child killed"):
                    return
                continue
            if reply is None:                # closing while a request was in flight
                return

    def _send(self, job: _Scan | _Query | _Reset) -> None:
        conn = self._conn
        if isinstance(job, _Reset):
            conn.send(("reset",))
        elif isinstance(job, _Query):
            conn.send(("query", job.pose, job.reference_z))
        else:
            pts = job.points
            conn.send(("scan", pts.dtype.str, pts.shape, job.sensor_pose, job.query_pose,
                       job.reference_z, job.now))
            # a flat byte view (no copy); memoryview.cast refuses a 0-point array
            conn.send_bytes(pts.reshape(-1).view(np.uint8))

    def _receive(self) -> tuple | None:
        """The reply, waiting in ``poll`` steps so a close or a stall is noticed."""
        start = time.monotonic()
        while not self._conn.poll(self.poll_period):
            if self._closing:
                return None
            if time.monotonic() - start > self.stall_timeout:
                raise TimeoutError("no answer")
        return self._conn.recv()

    def _answered(self, job: _Scan | _Query | _Reset, reply: tuple) -> None:
        if reply[0] == "error":
            self.errors += 1
            now = time.monotonic()
            if now - self._last_error_log >= ERROR_LOG_PERIOD:  # e.g. every scan out of range
                self._last_error_log = now
                self._log_error(f"terrain map: request failed in the map process "
                                f"({self.errors} so far): {reply[1]}")
        else:
            _, height, stats, scan_time = reply
            if stats is not None:
                self.inserted_scans += 1
                self.last_insert = stats
            if height is not None:
                pose = job.query_pose if isinstance(job, _Scan) else job.pose
                self._answer = MapAnswer(height, pose, job.now, scan_time, job.epoch)
        self._fault = None                   # the (new) child answers

    def _child_died(self, job: _Scan | _Query | _Reset | None, why: str) -> bool:
        """Report, forget the answer, restart within the budget; False: give up."""
        self._fault = DIED
        self._answer = None
        if isinstance(job, _Scan):
            self.lost_scans += 1
        _wait(self._proc, 0.1)
        self._conn.close()
        now = time.monotonic()
        while self._restart_times and now - self._restart_times[0] > self.restart_window:
            self._restart_times.popleft()
        if len(self._restart_times) >= self.max_restarts:
            self._fault = f"{DIED} (not restarted: {self.max_restarts} restarts in " \
                          f"{self.restart_window:g} s)"
            self._log_error(f"{self._fault}; {why}. The height ahead stays unknown.")
            self._proc = None
            return False
        self._log_error(f"{DIED} ({why}); restarting it with an empty map, the height "
                        f"ahead is unknown until it has a new scan")
        with self._cond:
            if self._closing:
                self._proc = None
                return False
            self._restart_times.append(now)
            self.restarts += 1
            self._start_child()
        return True


def _wait(proc: subprocess.Popen, timeout: float) -> int | None:
    """The exit code within ``timeout`` (reaping the child), or None if it still runs."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def _pose(pose: Pose | tuple) -> Pose:
    """A Pose of float64 arrays (pickled exactly, compared by value in tests)."""
    return Pose(np.asarray(pose[0], dtype=np.float64), np.asarray(pose[1], dtype=np.float64))


__all__ = ["DIED", "LocalMap", "MapAnswer", "MapBackend", "MapWorker", "count_nonfinite"]
