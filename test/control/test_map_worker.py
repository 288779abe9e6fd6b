"""The terrain map in a child process (MapWorker): same answers as in-process, reset,
death and restart, bounded queue, no orphans. Real child processes, no mocks."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import astuple

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from creps_ros.control.flipper_loop import FlipperLoop, LoopConfig
from creps_ros.control.map_worker import DIED, LocalMap, MapWorker
from creps_ros.perception.frames import Pose, compose_poses, inverse_transform_points
from creps_ros.perception.terrain_map import HeightStatus, TerrainMapConfig
from creps_ros.safety.certificate import CertificateVerifier
from test.control.test_flipper_loop import KEY, activate, feed

MOUNT = Pose(np.array([0.14, 0.0, 0.16]), np.array([0.0, 0.0, 0.0, 1.0]))
BASE_HEIGHT = 0.092


def base_pose(x: float, yaw: float = 0.0) -> Pose:
    return Pose.from_xyz_rpy(x, 0.0, BASE_HEIGHT, yaw=yaw)


def terrain_scan(base: Pose, rng: np.random.Generator, n: int = 1500,
                 nan_rows: int = 0) -> np.ndarray:
    """Points on the ground ahead of ``base`` with a 6 cm step at x > 1.0, laser frame."""
    x = base.position[0] + rng.uniform(0.2, 1.2, n)
    y = rng.uniform(-0.3, 0.3, n)
    z = np.where(x > 1.0, 0.06, 0.0) + rng.normal(0.0, 0.003, n)
    pts = inverse_transform_points(np.stack([x, y, z], 1), compose_poses(base, MOUNT))
    pts[:nan_rows, rng.integers(0, 3)] = np.nan
    return pts


def same_query(a, b) -> bool:
    """HeightQuery equality with NaN == NaN (an unknown height is NaN in both)."""
    return all((u == v) or (isinstance(u, float) and math.isnan(u) and math.isnan(v))
               for u, v in zip(astuple(a), astuple(b), strict=True))


@pytest.fixture
def worker():
    errors: list[str] = []
    w = MapWorker(TerrainMapConfig(), log_error=errors.append)
    w.errors_logged = errors
    yield w
    w.close()


def wait_for(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_answers_equal_the_in_process_map(worker):
    local = LocalMap(TerrainMapConfig())
    rng = np.random.default_rng(7)
    t = 0.0
    # drive forward past the prune distance and the step; one scan with NaN rows, one in
    # float32; pose-only queries between scans (turned, moved, off the map)
    for k, x in enumerate(np.arange(0.0, 1.0, 0.08)):
        t += 0.1
        base = base_pose(float(x))
        pts = terrain_scan(base, rng, nan_rows=40 if k == 3 else 0)
        if k == 5:
            pts = pts.astype(np.float32)
        sensor = compose_poses(base, MOUNT)
        ref = float(base.position[2]) - BASE_HEIGHT
        assert worker.insert_scan(t, pts, sensor, base, ref) == \
            local.insert_scan(t, pts, sensor, base, ref)
        assert worker.wait_idle()
        w, lo = worker.latest(), local.latest()
        assert same_query(w.height, lo.height), (k, w.height, lo.height)
        assert w.scan_time == lo.scan_time == t and w.requested_at == t
        np.testing.assert_array_equal(w.pose.position, base.position)
        stats, ref_stats = worker.last_insert, local.terrain.last_insert
        assert astuple(stats)[:5] == astuple(ref_stats)[:5] and stats.pruned == ref_stats.pruned
        for q in (base_pose(float(x) + 0.3, yaw=0.4), base_pose(float(x) + 0.7), base_pose(5.0)):
            worker.query(t + 0.01, q, ref)
            local.query(t + 0.01, q, ref)
            assert worker.wait_idle()
            assert same_query(worker.latest().height, local.latest().height)
    statuses = {worker.latest().height.status}
    worker.query(t, base_pose(0.5), 0.0)
    assert worker.wait_idle()
    statuses.add(worker.latest().height.status)
    assert statuses == {HeightStatus.OK, HeightStatus.UNKNOWN}  # both kinds were compared
    assert worker.errors_logged == [] and worker.dropped_scans == 0 and worker.fault() is None


def test_reset_clears_the_child_map(worker):
    rng = np.random.default_rng(1)
    base = base_pose(0.0)
    pts = terrain_scan(base, rng)
    worker.insert_scan(1.0, pts, compose_poses(base, MOUNT), base, 0.0)
    assert worker.wait_idle() and worker.latest().height.ok
    worker.reset()
    assert worker.latest() is None           # at once, before the child has cleared its map
    worker.query(1.1, base, 0.0)
    assert worker.wait_idle()
    after = worker.latest()
    assert after.height.status is HeightStatus.UNKNOWN and after.scan_time is None
    # an answer to a request made before the reset never shows up afterwards
    worker.insert_scan(1.2, pts, compose_poses(base, MOUNT), base, 0.0)
    worker.reset()
    assert worker.wait_idle() and worker.latest() is None
    worker.insert_scan(1.3, pts, compose_poses(base, MOUNT), base, 0.0)
    assert worker.wait_idle() and worker.latest().height.ok
    assert worker.latest().scan_time == 1.3


def test_a_killed_child_is_restarted_and_the_loop_holds_the_safe_pose_meanwhile():
    errors: list[str] = []
    cfg = LoopConfig(safe_pose=(0.7, -0.7))
    worker = MapWorker(cfg.map, log_error=errors.append)
    loop = FlipperLoop(cfg, CertificateVerifier(KEY), map_backend=worker)
    try:
        activate(loop)
        feed(loop, 1.0, pitch=-0.1)
        assert worker.wait_idle()
        assert loop.step(1.0).mode == "policy"
        first = worker.pid
        os.kill(first, signal.SIGKILL)
        assert wait_for(lambda: worker.fault() is not None)
        out = loop.step(1.01)
        assert (out.mode, out.front, out.rear) == ("safe", 0.7, -0.7)
        assert DIED in out.reasons and math.isnan(out.height_ahead)
        assert wait_for(lambda: worker.pid not in (None, first) and worker.restarts == 1)
        assert any(DIED in e and "restarting" in e for e in errors), errors
        # the new child has an empty map: safe until a scan is in, then the policy again
        feed(loop, 1.1, points=False)
        assert worker.wait_idle()
        assert loop.step(1.1).mode == "safe"
        feed(loop, 1.2)
        assert worker.wait_idle()
        out = loop.step(1.2)
        assert out.mode == "policy", out.reasons
        assert out.height_ahead == pytest.approx(0.0, abs=0.03)
        second = worker.pid
    finally:
        loop.close()
    assert not _alive(first) and not _alive(second) and worker.pid is None


def test_restarts_are_bounded():
    errors: list[str] = []
    worker = MapWorker(TerrainMapConfig(), max_restarts=1, log_error=errors.append)
    try:
        pid = worker.pid
        os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: worker.restarts == 1 and worker.pid not in (None, pid))
        os.kill(worker.pid, signal.SIGKILL)
        assert wait_for(lambda: "not restarted" in (worker.fault() or ""))
        assert worker.restarts == 1 and worker.pid is None
        assert "not restarted" in errors[-1]
    finally:
        worker.close()


@pytest.mark.parametrize("n_points", [1500, 40000])  # waits for the answer / in the send
def test_a_stalled_child_is_killed_and_replaced(n_points):
    errors: list[str] = []
    worker = MapWorker(TerrainMapConfig(), stall_timeout=0.5, log_error=errors.append)
    try:
        base = base_pose(0.0)
        pts = terrain_scan(base, np.random.default_rng(3), n=n_points)
        worker.insert_scan(1.0, pts, compose_poses(base, MOUNT), base, 0.0)
        assert worker.wait_idle()
        pid = worker.pid
        os.kill(pid, signal.SIGSTOP)         # alive but never answers
        worker.insert_scan(1.1, pts, compose_poses(base, MOUNT), base, 0.0)
        assert wait_for(lambda: worker.restarts == 1, 10.0)
        assert any("stalled" in e for e in errors), errors
        assert worker.lost_scans == 1
        assert wait_for(lambda: not _alive(pid))  # killed; reaped once it has died
    finally:
        worker.close()


def test_a_map_that_stops_inserting_makes_the_loop_stale():
    """Scans keep arriving but the child answers nothing: the previous answer ages past
    points_timeout and the loop goes to the safe pose."""
    cfg = LoopConfig(points_timeout=0.3)
    worker = MapWorker(cfg.map, stall_timeout=60.0)
    loop = FlipperLoop(cfg, CertificateVerifier(KEY), map_backend=worker)
    pid = worker.pid
    try:
        activate(loop)
        feed(loop, 1.0)
        assert worker.wait_idle() and loop.step(1.0).mode == "policy"
        os.kill(pid, signal.SIGSTOP)
        feed(loop, 1.2)
        assert loop.step(1.2).mode == "policy"  # the previous answer, 0.2 s old
        feed(loop, 1.4)
        out = loop.step(1.4)
        assert out.mode == "safe" and any("terrain map stale" in r for r in out.reasons)
    finally:
        os.kill(pid, signal.SIGCONT)
        loop.close()


def test_scans_faster_than_the_child_are_dropped_oldest_first(worker):
    rng = np.random.default_rng(5)
    base = base_pose(0.0)
    sensor = compose_poses(base, MOUNT)
    big = terrain_scan(base, rng, n=20000)   # ~20+ ms per insert in the child
    n = 40
    for i in range(n):
        worker.insert_scan(float(i), big, sensor, base, 0.0)
        assert len(worker._scans) <= 1       # bounded: one waiting, one in flight
    assert worker.wait_idle(30.0)
    assert worker.dropped_scans > n // 2
    assert worker.inserted_scans + worker.dropped_scans == n
    assert worker.latest().scan_time == float(n - 1)  # the newest scan is never dropped


def test_close_and_parent_death_leave_no_child():
    worker = MapWorker(TerrainMapConfig())
    pid = worker.pid
    assert _alive(pid)
    worker.close()
    assert not _alive(pid)
    # a parent killed without closing: the child sees its pipe close and exits
    code = textwrap.dedent("""
        import sys, time
        from creps_ros.control.map_worker import MapWorker
        from creps_ros.perception.terrain_map import TerrainMapConfig
        w = MapWorker(TerrainMapConfig())
        print(w.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert _alive(child)
    parent.kill()
    parent.wait()
    assert wait_for(lambda: not _alive(child), 10.0)


def _alive(pid: int | None) -> bool:
    """Whether ``pid`` runs (a zombie, exited but not yet reaped, counts as gone)."""
    if pid is None:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_scan_without_points_is_answered(worker):
    """Was: memoryview.cast refused the 0-point array and the worker thread died, so the map
    stayed silently stale (the node held the safe pose with a "map behind" log)."""
    base = base_pose(0.0)
    sensor = compose_poses(base, MOUNT)
    for pts in (np.zeros((0, 3)), np.zeros((0, 3), np.float32)):
        assert worker.insert_scan(1.0, pts, sensor, base, 0.0) == 0
        assert worker.wait_idle()
        assert worker.fault() is None and worker.latest() is not None
    worker.insert_scan(1.1, terrain_scan(base, np.random.default_rng(1)), sensor, base, 0.0)
    assert worker.wait_idle() and worker.inserted_scans == 3 and worker.restarts == 0


def test_an_exception_in_the_worker_thread_is_a_child_fault_and_recovered(worker):
    """Any error handing a request over counts as the child's death: reported by fault(),
    logged, the child killed and restarted, and the next scan is answered again."""
    base = base_pose(0.0)
    sensor = compose_poses(base, MOUNT)
    scan = terrain_scan(base, np.random.default_rng(2))
    first = worker.pid
    send = worker._send
    fail = {"once": True}

    def broken_send(job):
        if fail.pop("once", False):
            raise RuntimeError("injected")
        send(job)

    worker._send = broken_send
    worker.insert_scan(1.0, scan, sensor, base, 0.0)
    assert wait_for(lambda: worker.restarts == 1)
    assert any("RuntimeError('injected')" in e for e in worker.errors_logged)
    assert not _alive(first) and worker.lost_scans == 1
    assert worker.fault() == DIED                    # until the new child answers
    worker.insert_scan(1.1, scan, sensor, base, 0.0)
    assert worker.wait_idle()
    assert worker.fault() is None and worker.latest().scan_time == 1.1


_coordinates = st.one_of(st.floats(-3.0, 3.0),
                         st.floats(allow_nan=True, allow_infinity=True))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(_coordinates, _coordinates, _coordinates), max_size=40),
       st.sampled_from([np.float64, np.float32]))
def test_any_scan_is_answered_and_the_worker_stays_up(worker, rows, dtype):
    """Whatever points a cloud converts to (none, NaN, inf, far away), the child answers
    (a map error is logged and counted, not fatal) and never restarts."""
    base = base_pose(0.0)
    with np.errstate(all="ignore"):                  # float32 overflow, inf - inf
        pts = np.array(rows, dtype=dtype).reshape(-1, 3)
        worker.insert_scan(1.0, pts, compose_poses(base, MOUNT), base, 0.0)
    assert worker.wait_idle()
    assert worker.fault() is None and worker.restarts == 0


def test_the_scan_time_is_that_of_the_newest_scan_that_inserted_points(worker):
    """A scan whose points all miss the map (NaN, or outside its box) is answered but does
    not make the map look fresh, in the child and in this process alike."""
    local = LocalMap(TerrainMapConfig())
    base = base_pose(0.0)
    sensor = compose_poses(base, MOUNT)
    good = terrain_scan(base, np.random.default_rng(3))
    for t, pts in ((1.0, good), (2.0, np.full((500, 3), np.nan)),
                   (3.0, np.full((500, 3), 50.0)), (4.0, np.zeros((0, 3)))):
        worker.insert_scan(t, pts, sensor, base, 0.0)
        local.insert_scan(t, pts, sensor, base, 0.0)
        assert worker.wait_idle()
        assert worker.latest().requested_at == t
        assert worker.latest().scan_time == local.latest().scan_time == 1.0
    worker.insert_scan(5.0, good, sensor, base, 0.0)
    assert worker.wait_idle() and worker.latest().scan_time == 5.0
