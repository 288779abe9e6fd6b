"""Times as integer nanoseconds: float seconds to the nearest nanosecond and back, exactly."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

from hypothesis import given
from hypothesis import strategies as st

from creps_ros.common.stamps import NS_PER_S, ns_from_seconds, ns_of, seconds_of


def stamp(ns: int) -> SimpleNamespace:
    return SimpleNamespace(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def test_a_wall_clock_time_survives_a_stamp_bit_for_bit():
    t = time.time()
    assert seconds_of(stamp(ns_from_seconds(t))) == t
    # the float product loses it: 1.7e9 s has a spacing of 238 ns, t * 1e9 rounds by 128 ns
    t = 1_700_000_000.1234567
    assert seconds_of(stamp(ns_from_seconds(t))) == t


@given(st.floats(min_value=2.0**24, max_value=2.0**31, allow_nan=False))
def test_every_wall_clock_time_round_trips(t):
    # from 2^24 s (194 days after the epoch) on, floats are over 2 ns apart, so the nearest
    # nanosecond leads back to the same float; below that a stamp keeps nanoseconds only
    assert seconds_of(stamp(ns_from_seconds(t))) == t


def test_short_times_keep_the_nearest_nanosecond():
    assert seconds_of(stamp(ns_from_seconds(1.2345678904))) == 1.234567890


def test_nanoseconds_and_non_finite_seconds():
    assert ns_of(SimpleNamespace(sec=3, nanosec=250_000_000)) == 3_250_000_000
    assert seconds_of(SimpleNamespace(sec=-2, nanosec=300_000_000)) == -1.7
    assert ns_from_seconds(math.nan) == ns_from_seconds(math.inf) == 0
    assert ns_from_seconds(0.1) == 100_000_000
