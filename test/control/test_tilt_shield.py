"""The flipper loop's tilt shield: latch, hold, release with hysteresis, refused tilt."""

from __future__ import annotations

import math

import pytest

from creps_ros.control.flipper_loop import (
    SHIELD_REASON,
    TRIPPED_REASON,
    FlipperLoop,
    LoopConfig,
    Mode,
)
from creps_ros.perception.frames import quaternion_from_euler
from creps_ros.safety.certificate import CertificateVerifier
from test.control.test_flipper_loop import KEY, activate, feed

RECOVERY = (0.3, -0.2)
SAFE = (0.7, -0.7)


def shield_loop(**kw) -> FlipperLoop:
    cfg = dict(safe_pose=SAFE, recovery_pose=RECOVERY, shield_latch_deg=35.0,
               shield_release_deg=25.0)
    cfg.update(kw)
    loop = FlipperLoop(LoopConfig(**cfg), CertificateVerifier(KEY))
    assert activate(loop)[0]
    return loop


def at(loop: FlipperLoop, now: float, pitch_deg: float = 0.0, roll_deg: float = 0.0):
    """Fresh inputs at ``now`` with the body pitched / rolled, then the command."""
    feed(loop, now, imu=False)
    q = quaternion_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
    assert loop.on_imu(now, tuple(float(v) for v in q)) is None
    return loop.step(now)


def test_a_tilt_above_the_latch_threshold_gives_the_recovery_pose():
    loop = shield_loop()
    assert at(loop, 1.0, -20.0).mode is Mode.POLICY
    assert at(loop, 1.1, -34.0).mode is Mode.POLICY      # below the latch threshold
    out = at(loop, 1.2, -36.0)                           # nose up 36 deg
    assert out.mode is Mode.SHIELD and (out.front, out.rear) == RECOVERY
    assert out.reasons[0].startswith(SHIELD_REASON) and "36.0 deg above 35" in out.reasons[0]
    assert out.tilt == pytest.approx(36.0)


def test_the_shield_holds_until_below_the_release_threshold():
    loop = shield_loop()
    at(loop, 1.0, -40.0)
    for i, pitch in enumerate((-34.0, -30.0, -26.0, -25.5)):   # between release and latch
        out = at(loop, 1.1 + 0.1 * i, pitch)
        assert out.mode is Mode.SHIELD, (pitch, out)
        assert "peak 40.0" in out.reasons[0]
    out = at(loop, 2.0, -24.0)
    assert out.mode is Mode.SAFE and out.reasons == (TRIPPED_REASON,)  # released
    # a tilt between the thresholds does not latch again
    assert at(loop, 2.1, -30.0).mode is Mode.SAFE


def test_the_policy_that_latched_the_shield_runs_again_only_when_certified_anew():
    loop = shield_loop()
    at(loop, 1.0, -40.0)
    out = at(loop, 1.5, -5.0)                            # released, level
    assert out.mode is Mode.SAFE and (out.front, out.rear) == SAFE
    assert out.reasons == (TRIPPED_REASON,)
    assert activate(loop, now=1.6)[0]                    # a new certificate
    assert at(loop, 1.7, -5.0).mode is Mode.POLICY
    assert at(loop, 1.8, -40.0).mode is Mode.SHIELD      # and it can trip it again


def test_roll_and_pitch_count_together():
    loop = shield_loop()
    assert at(loop, 1.0, 0.0, 30.0).mode is Mode.POLICY
    out = at(loop, 1.1, 0.0, 36.0)                       # rolled, level in pitch
    assert out.mode is Mode.SHIELD and "roll +36.0" in out.reasons[0]
    loop = shield_loop()
    out = at(loop, 1.0, -26.0, 26.0)                     # each below 35, together 36.1
    assert out.mode is Mode.SHIELD and out.tilt == pytest.approx(36.1, abs=0.1)


def test_the_shield_overrides_the_watchdog_and_a_disabled_controller():
    loop = shield_loop()
    at(loop, 1.0, -40.0)
    loop.enabled = False
    out = at(loop, 1.1, -38.0)
    assert out.mode is Mode.SHIELD and (out.front, out.rear) == RECOVERY
    assert "controller disabled" in out.reasons
    loop.enabled = True
    out = loop.step(5.0)                                 # every input stale
    assert out.mode is Mode.SHIELD and any("imu stale" in r for r in out.reasons)
    assert math.isnan(out.tilt)


def test_a_refused_tilt_neither_latches_nor_releases():
    loop = shield_loop()
    at(loop, 1.0, -10.0)
    assert loop.on_imu(1.05, (math.nan, 0.0, 0.0, 1.0)) is not None
    out = loop.step(1.05)                 # the last good sample, as for the pitch
    assert out.mode is Mode.POLICY and out.tilt == pytest.approx(10.0)
    at(loop, 1.1, -40.0)
    for t, q in ((1.15, (math.nan, 0.0, 0.0, 1.0)), (1.2, (0.0, 0.0, 0.0, 0.0)),
                 (1.25, (math.inf, 0.0, 0.0, 1.0))):
        assert loop.on_imu(t, q) is not None
        out = loop.step(t)
        assert out.mode is Mode.SHIELD, out
        assert "tilt not measured now (imu value refused" in out.reasons[0]
    out = loop.step(1.5)                  # refused for longer than imu_timeout
    assert out.mode is Mode.SHIELD and (out.front, out.rear) == RECOVERY
    assert any("imu stale" in r for r in out.reasons)
    out = at(loop, 1.6, -5.0)                            # measured again, and level
    assert out.mode is Mode.SAFE and out.reasons == (TRIPPED_REASON,)


def test_no_shield_when_switched_off():
    loop = shield_loop(shield=False)
    assert at(loop, 1.0, -60.0).mode is Mode.POLICY


@pytest.mark.parametrize("kw", [
    {"shield_latch_deg": 25.0, "shield_release_deg": 25.0},
    {"shield_latch_deg": 20.0, "shield_release_deg": 30.0},
    {"shield_latch_deg": 95.0},
    {"recovery_pose": (2.0, 0.0)},
    {"recovery_pose": (0.0, math.nan)},
])
def test_a_shield_configuration_that_cannot_work_is_refused(kw):
    with pytest.raises(ValueError):
        LoopConfig(**kw)


@pytest.mark.parametrize("roll_deg, pitch_deg", [(180.0, 0.0), (-179.0, 0.0), (0.0, 120.0),
                                                 (90.0, 0.0)])
def test_an_upside_down_or_sideways_robot_latches_the_shield(roll_deg, pitch_deg):
    """An IMU reading of 180 deg roll (upside down), 120 deg pitch (over backwards) or 90
    deg roll (on its side): the tilt is the angle of the body's z axis from vertical, so
    each latches the shield (was a reliability finding: 180 deg roll kept the policy)."""
    loop = shield_loop()
    out = at(loop, 1.0, pitch_deg, roll_deg)
    assert out.mode is Mode.SHIELD and (out.front, out.rear) == RECOVERY, out
    assert out.tilt >= 89.0
