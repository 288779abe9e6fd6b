"""The watchdog's re-send schedule: a command at least once per period (no ROS, no clock:
ticks and times are given, so the results do not depend on the machine's load)."""

from __future__ import annotations

import itertools

import pytest

from creps_ros.control.resend import ResendSchedule

PERIOD = 0.02


def run(schedule: ResendSchedule, tick_times: list[float],
        imu_times: list[float] = ()) -> list[float]:
    """Command times from ticks at ``tick_times`` and IMU-driven commands at ``imu_times``
    (each tick and IMU message handled at its time, in time order)."""
    events = sorted([(t, "tick") for t in tick_times] + [(t, "imu") for t in imu_times])
    sent = []
    for t, kind in events:
        if kind == "imu" or schedule.tick(t):
            schedule.sent(t)
            sent.append(t)
    return sent


def jittered_ticks(n: int, tick: float, jitter: list[float]) -> list[float]:
    """Ticks on rcl's fixed grid, each woken late by a jitter in [0, tick/4)."""
    return [k * tick + jitter[k % len(jitter)] for k in range(1, n + 1)]


# wake-up delays that made the old check skip: a tick woken earlier relative to its
# predecessor than the last command was
JITTER = [0.0004, 0.0001, 0.0003, 0.0, 0.0002, 0.00005]


def test_without_imu_the_rate_is_exactly_the_configured_one_despite_jitter():
    """Was: 34.8 commands/s at rate_hz 50 (a tick that woke slightly early skipped)."""
    s = ResendSchedule(PERIOD)
    ticks = jittered_ticks(2 * 100 * 2, s.tick_period, JITTER)   # 4 s of ticks at 2/period
    sent = run(s, ticks)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert len(sent) == 200
    assert max(gaps) <= PERIOD + max(JITTER)


def test_the_old_measured_rule_skipped_ticks():
    """The rule this replaces, on the same ticks (one tick per period): it loses commands,
    which is what the schedule must not do."""
    ticks = jittered_ticks(200, PERIOD, JITTER)
    last, sent = -1e18, []
    for t in ticks:
        if t - last >= PERIOD * 0.999:
            last = t
            sent.append(t)
    assert len(sent) < 150


def test_after_an_imu_command_the_next_one_comes_within_a_period():
    s = ResendSchedule(PERIOD)
    ticks = jittered_ticks(400, s.tick_period, [0.0])
    # a slow IMU (45 Hz, below rate_hz), starting between two ticks
    imu = [0.0033 + k / 45.0 for k in range(80)]
    sent = run(s, ticks, imu)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert max(gaps) <= PERIOD + 1e-12


def test_a_fast_imu_gets_no_extra_commands():
    s = ResendSchedule(PERIOD)
    ticks = jittered_ticks(200, s.tick_period, JITTER)
    imu = [0.001 + k * 0.005 for k in range(400)]                 # 200 Hz
    sent = run(s, ticks, imu)
    assert len(sent) == len(imu)


def test_lost_ticks_are_made_up_by_the_measured_backstop():
    """rcl drops ticks that are more than a period late: after a 50 ms stall the first tick
    sends, although the count has not reached its limit."""
    s = ResendSchedule(PERIOD)
    assert s.tick(0.01) is True                  # no command yet
    s.sent(0.01)
    assert s.tick(0.065) is True                 # one tick, 55 ms after the last command


def test_a_new_period_applies_from_the_next_tick():
    s = ResendSchedule(PERIOD)
    s.set_period(0.1)
    assert s.tick_period == pytest.approx(0.05)
    sent = run(s, [0.05 * k for k in range(1, 41)])
    assert len(sent) == 20
    with pytest.raises(ValueError):
        s.set_period(0.0)
