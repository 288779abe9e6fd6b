"""Watchdog and certified activation of the flipper control loop (no ROS)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from creps_ros.control.flipper_loop import FlipperLoop, LoopConfig
from creps_ros.perception.frames import Pose, inverse_transform_points, quaternion_from_euler
from creps_ros.safety.certificate import CertificateVerifier, issue
from test.fuzz import FUZZ, hostile_texts

KEY = bytes(range(32))
OMEGA = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]
LEVEL = (0.0, 0.0, 0.0, 1.0)


def flat_scan(mount_pose_world: Pose) -> np.ndarray:
    """Points on flat ground 0.3..1.2 m ahead of the base, in the laser frame."""
    xs, ys = np.meshgrid(np.linspace(0.2, 1.2, 60), np.linspace(-0.3, 0.3, 20))
    world = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    return inverse_transform_points(world, mount_pose_world)


def make_loop(**kw) -> FlipperLoop:
    return FlipperLoop(LoopConfig(safe_pose=(0.7, -0.7), **kw), CertificateVerifier(KEY))


def feed(loop: FlipperLoop, now: float, imu=True, odom=True, points=True, pitch=0.0) -> None:
    if odom:
        loop.on_odom(now, (0.0, 0.0, 0.092), LEVEL)
    if imu:
        loop.on_imu(now, (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)))
    if points:
        mount = Pose(np.array([0.14, 0.0, 0.252]), quaternion_from_euler(0, 0, 0))
        loop.on_points(now, flat_scan(mount))


def activate(loop: FlipperLoop, now: float = 0.0, omega=OMEGA) -> tuple[bool, str]:
    wire = issue(KEY, omega, candidate_id="c", now=now, validity_s=10.0, model_id="m")
    return loop.offer_certificate(wire, now)


def test_certified_policy_runs_on_fresh_inputs():
    loop = make_loop()
    assert activate(loop)[0]
    feed(loop, 1.0, pitch=-0.1)
    out = loop.step(1.0)
    assert out.mode == "policy", out.reasons
    assert out.height_ahead == pytest.approx(0.0, abs=0.03)
    assert out.pitch == pytest.approx(-0.1)
    assert out.front == pytest.approx(0.5 * -0.1 + 2.0 * out.height_ahead + 0.3)
    assert out.rear == pytest.approx(-0.2)


def test_no_policy_gives_safe_pose():
    loop = make_loop()
    feed(loop, 1.0)
    out = loop.step(1.0)
    assert (out.mode, out.front, out.rear) == ("safe", 0.7, -0.7)
    assert "no certified policy" in out.reasons


def test_watchdog_falls_back_when_imu_stops_and_recovers():
    loop = make_loop(imu_timeout=0.2)
    activate(loop)
    feed(loop, 1.0)
    assert loop.step(1.05).mode == "policy"
    feed(loop, 1.5, imu=False)  # odom and points keep coming, the IMU does not
    out = loop.step(1.5)
    assert out.mode == "safe" and any("imu stale" in r for r in out.reasons)
    feed(loop, 1.6)
    assert loop.step(1.6).mode == "policy"


def test_a_refused_imu_sample_holds_the_last_good_pitch_until_imu_timeout():
    """Was: every refused sample was a reason for the safe pose, so one NaN sample cost
    one safe-pose command and back (199 switches in 2 s at 50 bad samples/s)."""
    loop = make_loop(imu_timeout=0.2)
    activate(loop)
    feed(loop, 1.0, pitch=-0.1)
    assert loop.on_imu(1.01, (float("nan"), 0.0, 0.0, 1.0)).startswith("imu value refused")
    out = loop.step(1.01)
    assert out.mode == "policy", out.reasons
    assert out.pitch == pytest.approx(-0.1)          # the last good one
    # only refused samples from then on: stale once the last good one is imu_timeout old,
    # and the reason says why
    loop.on_imu(1.19, (float("nan"), 0.0, 0.0, 1.0))
    assert loop.step(1.19).mode == "policy"
    loop.on_imu(1.21, (float("nan"), 0.0, 0.0, 1.0))
    out = loop.step(1.21)
    assert out.mode == "safe"
    assert any(r.startswith("imu stale") and "imu value refused" in r for r in out.reasons)
    feed(loop, 1.22)
    assert loop.step(1.22).mode == "policy"


@pytest.mark.parametrize("offset", [36_000.0, -1.7e9, -2**31 - 1.0, 1.01, -1.01,
                                    float("nan")])
def test_an_imu_stamp_far_from_the_clock_is_refused_and_the_pose_goes_safe(offset):
    """Stamps 10 h ahead, at 1970, at int32-min, just over the limit either way: the
    sample is refused like a bad value (the last good pitch until imu_timeout, then the
    safe pose with the stamp named)."""
    loop = make_loop(imu_timeout=0.2, max_imu_stamp_offset=1.0)
    activate(loop)
    feed(loop, 1.0, pitch=-0.1)
    q = (0.0, math.sin(-0.25), 0.0, math.cos(-0.25))   # nose up 0.5 rad: not taken
    assert loop.on_imu(1.1, q, stamp_offset=offset).startswith("imu stamp refused")
    assert loop.step(1.1).pitch == pytest.approx(-0.1)
    loop.on_imu(1.25, q, stamp_offset=offset)
    out = loop.step(1.25)
    assert out.mode == "safe"
    assert any(r.startswith("imu stale") and "imu stamp refused" in r for r in out.reasons)


def test_an_imu_stamp_within_the_limit_or_unchecked_is_taken():
    loop = make_loop(max_imu_stamp_offset=1.0)
    activate(loop)
    feed(loop, 1.0)
    q = (0.0, math.sin(-0.05), 0.0, math.cos(-0.05))
    assert loop.on_imu(1.1, q, stamp_offset=-0.99) is None
    assert loop.on_imu(1.11, q, stamp_offset=None) is None     # unstamped
    unchecked = make_loop(max_imu_stamp_offset=0.0)
    assert unchecked.on_imu(1.0, q, stamp_offset=1e9) is None


def test_bad_imu_samples_among_good_ones_never_switch_the_mode():
    """50 bad samples/s among 50 good ones for 2 s: the policy runs on every command."""
    loop = make_loop(imu_timeout=0.2)
    activate(loop)
    feed(loop, 1.0)
    modes = []
    for i in range(200):
        now = 1.0 + 0.01 * i
        if i % 2:
            loop.on_imu(now, (float("nan"), 0.0, 0.0, 1.0))
        else:
            feed(loop, now, points=i % 10 == 0)
        modes.append(loop.step(now).mode)
    assert set(modes) == {"policy"}


def test_no_good_imu_yet_names_the_refusal():
    loop = make_loop()
    activate(loop)
    feed(loop, 1.0, imu=False)
    assert loop.on_imu(1.0, (0.0, 0.0, 0.0, 0.0)) is not None
    out = loop.step(1.0)
    assert out.mode == "safe"
    assert any(r.startswith("no imu yet") and "norm 0" in r for r in out.reasons), out.reasons


def test_a_quaternion_slightly_off_unit_norm_is_normalised():
    """|q| = 1.044 (|q|^2 = 1.09, within the tolerance): used as the rotation it stands for."""
    loop = make_loop()
    activate(loop)
    feed(loop, 1.0)
    pitch = -0.2
    q = (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))
    assert loop.on_imu(1.01, tuple(1.044 * v for v in q)) is None
    assert loop.step(1.01).pitch == pytest.approx(pitch)
    yaw = 0.3
    loop.on_odom(1.01, (0.0, 0.0, 0.092), tuple(1.044 * v for v in
                                              (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))))
    assert np.linalg.norm(loop._odom[1].orientation) == pytest.approx(1.0)


def test_a_zero_odometry_quaternion_is_refused_with_a_reason():
    loop = make_loop()
    activate(loop)
    feed(loop, 1.0)
    loop.on_odom(1.01, (0.0, 0.0, 0.092), (0.0, 0.0, 0.0, 0.0))
    out = loop.step(1.01)
    assert out.mode == "safe"
    assert any(r.startswith("odometry refused") and "norm 0" in r for r in out.reasons)


def _nan_scan() -> np.ndarray:
    return np.full((1200, 3), np.nan)


@pytest.mark.parametrize("map_kind", ["local", "far_points"])
def test_scans_that_insert_no_points_do_not_keep_the_map_fresh(map_kind):
    """Was: all-NaN clouds reset the points watchdog, so the policy ran on the old map for
    as long as they came. Far-away finite points (outside the map box) insert nothing
    either: the map answer's scan_time stays that of the last scan that inserted."""
    loop = make_loop(points_timeout=1.0)
    activate(loop)
    feed(loop, 1.0)
    assert loop.step(1.0).mode == "policy"
    t = 1.0
    while t < 3.0:
        t += 0.1
        feed(loop, t, points=False)
        pts = _nan_scan() if map_kind == "local" else np.full((1200, 3), 50.0)
        dropped = loop.on_points(t, pts)
        assert dropped == (1200 if map_kind == "local" else 0)
    out = loop.step(t)
    assert out.mode == "safe"
    assert any("stale" in r for r in out.reasons), out.reasons
    feed(loop, t)                                    # a real scan: fresh again
    assert loop.step(t).mode == "policy"


def test_an_empty_scan_is_not_fresh_either():
    loop = make_loop(points_timeout=1.0)
    activate(loop)
    feed(loop, 1.0)
    feed(loop, 2.5, points=False)
    assert loop.on_points(2.5, np.zeros((0, 3))) == 0
    out = loop.step(2.5)
    assert out.mode == "safe" and any("point cloud stale" in r for r in out.reasons)


def test_timeouts_can_be_changed_while_running():
    loop = make_loop(imu_timeout=0.2)
    activate(loop)
    feed(loop, 1.0)
    feed(loop, 1.5, imu=False)
    assert loop.step(1.5).mode == "safe"
    loop.reconfigure(imu_timeout=1.0)
    assert loop.step(1.5).mode == "policy"
    loop.reconfigure(odom_timeout=0.1, points_timeout=5.0, max_probe_offset=0.01)
    assert (loop.config.odom_timeout, loop.config.points_timeout,
            loop.config.max_probe_offset) == (0.1, 5.0, 0.01)
    with pytest.raises(ValueError, match="base_height"):
        loop.reconfigure(base_height=0.2)


def test_unknown_terrain_and_disabled_controller_give_safe_pose():
    loop = make_loop()
    activate(loop)
    feed(loop, 1.0, points=False)
    assert any("no point cloud" in r for r in loop.step(1.0).reasons)
    feed(loop, 1.1)
    loop.enabled = False
    assert "controller disabled" in loop.step(1.1).reasons
    loop.enabled = True
    loop.reset_map()
    assert loop.step(1.1).mode == "safe"


def test_forged_and_replayed_certificates_keep_the_previous_policy():
    loop = make_loop()
    genuine = issue(KEY, OMEGA, candidate_id="g", now=0.0, validity_s=10.0, model_id="m")
    assert loop.offer_certificate(genuine, 0.1)[0]
    forged = issue(bytes(32), [0, 0, 1.5, 0, 0, 1.5], candidate_id="f", now=0.0,
                   validity_s=10.0, model_id="m")
    ok, reason = loop.offer_certificate(forged, 0.2)
    assert not ok and "bad_mac" in reason
    ok, reason = loop.offer_certificate(genuine, 0.3)
    assert not ok and "replayed" in reason
    tampered = json.loads(issue(KEY, OMEGA, candidate_id="t", now=0.0, validity_s=10.0,
                                model_id="m"))
    tampered["payload"]["omega"][2] = (1.5).hex()
    assert not loop.offer_certificate(json.dumps(tampered), 0.4)[0]
    np.testing.assert_array_equal(loop.policy.omega, OMEGA)
    assert loop.certificate.candidate_id == "g"


def test_a_height_measured_at_an_old_pose_is_not_acted_on():
    """A map process that fell behind (here: stopped answering after the first scan) keeps
    offering the height of where the robot was; once the robot has moved on by more than
    max_probe_offset, the loop holds the safe pose instead of using it."""
    from creps_ros.control.map_worker import LocalMap

    class StoppedMap(LocalMap):
        def insert_scan(self, now, points_sensor, sensor_pose, query_pose, reference_z):
            if self.latest() is None:
                return super().insert_scan(now, points_sensor, sensor_pose, query_pose,
                                           reference_z)
            return 0

        def query(self, now, pose, reference_z):
            if self.latest() is None and self._scan_time is not None:
                super().query(now, pose, reference_z)  # the first scan's own answer

    cfg = LoopConfig(safe_pose=(0.7, -0.7))
    loop = FlipperLoop(cfg, CertificateVerifier(KEY), map_backend=StoppedMap(cfg.map))
    assert activate(loop)[0]
    feed(loop, 1.0)
    first = loop.step(1.0)
    assert first.mode == "policy", first.reasons
    loop.on_odom(1.1, (0.03, 0.0, 0.092), LEVEL)  # 3 cm on: within max_probe_offset
    loop.on_imu(1.1, LEVEL)
    assert loop.step(1.1).mode == "policy"
    loop.on_odom(1.2, (0.30, 0.0, 0.092), LEVEL)  # 30 cm on, the map still answers for 0
    loop.on_imu(1.2, LEVEL)
    out = loop.step(1.2)
    assert out.mode == "safe"
    assert any("from the probe point" in r for r in out.reasons), out.reasons
    # turning on the spot moves the probe point too (0.45 m reach x 0.3 rad)
    loop2 = FlipperLoop(cfg, CertificateVerifier(KEY), map_backend=StoppedMap(cfg.map))
    assert activate(loop2)[0]
    feed(loop2, 1.0)
    loop2.on_odom(1.1, (0.0, 0.0, 0.092), (0.0, 0.0, math.sin(0.15), math.cos(0.15)))
    loop2.on_imu(1.1, LEVEL)
    assert loop2.step(1.1).mode == "safe"


# ----------------------------------------------------------------------------- hostile input


@pytest.mark.parametrize("quaternion", [(1e200, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0),
                                        (0.0, 0.0, 0.0, 1.3), (math.inf, 0.0, 0.0, 1.0)])
def test_odometry_that_is_no_rotation_gives_the_safe_pose_and_recovers(quaternion):
    """Was: a 1e200 quaternion normalised to 0 and the height query raised ValueError
    (with the map in the node's process, the exception ended the node)."""
    loop = make_loop()
    activate(loop)
    feed(loop, 1.0)
    loop.on_odom(1.01, (0.0, 0.0, 0.092), quaternion)    # never raises
    out = loop.step(1.01)
    assert out.mode == "safe" and out.reasons[0].startswith("odometry refused")
    assert (out.front, out.rear) == (0.7, -0.7)
    feed(loop, 1.02)
    assert loop.step(1.02).mode == "policy"


@pytest.mark.parametrize("wire", [
    "[" * 100_000 + "]" * 100_000,
    '{"payload": {"omega": ' + "1" * 5000 + '}, "mac": "00"}',
])
def test_unreadable_certificates_keep_the_previous_policy(wire):
    loop = make_loop()
    assert activate(loop)[0]
    good = json.loads(issue(KEY, [0.0] * 6, candidate_id="x", now=0.0, validity_s=10.0,
                            model_id="m"))
    for text in (wire, json.dumps({"payload": good["payload"], "mac": "é" * 64})):
        ok, reason = loop.offer_certificate(text, 0.5)
        assert not ok and reason.startswith("malformed")
    np.testing.assert_array_equal(loop.policy.omega, OMEGA)


_floats = st.one_of(st.floats(-2.0, 2.0), st.floats(allow_nan=True, allow_infinity=True))
_quaternions = st.one_of(
    st.tuples(_floats, _floats, _floats, _floats),
    st.floats(-0.5, 0.5).map(lambda a: (0.0, math.sin(a), 0.0, math.cos(a))),
)
_inputs = st.one_of(
    st.tuples(st.just("odom"), st.tuples(_floats, _floats, _floats), _quaternions),
    st.tuples(st.just("imu"), _quaternions),
    st.tuples(st.just("points"), st.lists(st.tuples(_floats, _floats, _floats),
                                          max_size=30)),
    st.tuples(st.just("certificate"), hostile_texts),
    st.tuples(st.just("good"),),
)


@FUZZ
@given(st.lists(_inputs, min_size=1, max_size=12))
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # inf points
def test_no_input_sequence_raises_or_commands_outside_the_limits(inputs):
    """The loop's inputs are the node's subscriptions after message conversion: whatever
    they carry, every step is a finite command within the joint limits. (on_points may
    raise ValueError for a scan the octree cannot take: documented, the node drops it.)"""
    loop = make_loop()
    assert activate(loop)[0]
    lo, hi = loop.config.front_limits
    now = 1.0
    for kind, *args in inputs:
        now += 0.01
        if kind == "odom":
            loop.on_odom(now, *args)
        elif kind == "imu":
            loop.on_imu(now, *args)
        elif kind == "points":
            try:
                loop.on_points(now, np.array(args[0], dtype=float).reshape(-1, 3))
            except ValueError as exc:
                assert "outside the octree" in str(exc)
        elif kind == "certificate":
            assert not loop.offer_certificate(args[0], now)[0]
        else:
            feed(loop, now)
        out = loop.step(now)
        for angle in (out.front, out.rear):
            assert math.isfinite(angle) and lo <= angle <= hi
