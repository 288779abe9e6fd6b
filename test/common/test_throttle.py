"""One warning per kind and period, with the count of those held back."""

from __future__ import annotations

from creps_ros.common.throttle import WarnThrottle


def test_one_warning_per_kind_and_period_with_the_held_back_count():
    out, now = [], [0.0]
    throttle = WarnThrottle(out.append, 5.0, lambda: now[0])
    assert throttle.warn("odom", "a")
    assert not throttle.warn("odom", "b") and not throttle.warn("odom", "c")
    assert throttle.warn("state", "s")                 # another kind: its own period
    now[0] = 4.999
    assert not throttle.warn("odom", "d")
    now[0] = 5.0
    assert throttle.warn("odom", "e")
    assert out == ["a", "s", "e (3 more of this kind held back)"]


def test_a_clock_that_steps_back_does_not_silence_a_kind():
    """(sim time reset to 0 after 1000 s would otherwise hold every warning for 1000 s)"""
    out, now = [], [1000.0]
    throttle = WarnThrottle(out.append, 1.0, lambda: now[0])
    throttle.warn("k", "a")
    now[0] = 0.0
    assert throttle.warn("k", "b")
    assert not throttle.warn("k", "c")
    assert out == ["a", "b"]
