"""The learner's tick-by-tick drive (creps_ros.learning.drive): decisions on stamps only."""

from __future__ import annotations

from creps_ros.learning.clear import ClearRule, ClearWatch
from creps_ros.learning.drive import TickDrive, TickPairs

TICK = 25_000_000


def test_a_tick_needs_its_odometry_and_a_state_at_or_after_it_in_either_order():
    pairs = TickPairs()
    assert pairs.on_odom(0, (0.0, 0.0, 0.0)) == []
    assert pairs.on_state(0) == [(0, (0.0, 0.0, 0.0))]
    assert pairs.on_state(TICK) == []                      # the state first, then the pose
    assert pairs.on_odom(TICK, (0.1, 0.0, 0.0)) == [(TICK, (0.1, 0.0, 0.0))]
    assert pairs.last == (TICK, (0.1, 0.0, 0.0))


def test_a_pose_older_than_the_last_goes_out_at_once_and_pairing_starts_again():
    """Was: an older pose was dropped, so after the robot's clock stepped back no tick
    reached the drive (and its jump check) until the clock had caught up: 30 s without a
    command, then the episode drove on and counted."""
    pairs = TickPairs()
    pairs.on_odom(10 * TICK, (0.1, 0.0, 0.0))
    assert pairs.on_state(10 * TICK) == [(10 * TICK, (0.1, 0.0, 0.0))]
    assert pairs.on_odom(2 * TICK, (0.2, 0.0, 0.0)) == [(2 * TICK, (0.2, 0.0, 0.0))]
    assert pairs.on_odom(3 * TICK, (0.3, 0.0, 0.0)) == []   # on the new clock: waits
    assert pairs.on_state(3 * TICK) == [(3 * TICK, (0.3, 0.0, 0.0))]


def test_the_drive_starts_at_the_first_tick_at_its_start_and_stops_at_the_duration():
    drive = TickDrive(start_ns=4 * TICK, speed=0.3, duration_ns=10 * TICK,
                      clear=ClearWatch(ClearRule(), 0.3))
    answers = [drive.on_tick(k * TICK, (0.01 * k, 0.0, 0.0)) for k in range(20)]
    assert answers[:4] == [None] * 4 and answers[4:14] == [0.3] * 10
    assert answers[14] == 0.0 and answers[15:] == [None] * 5
    assert drive.start == (4 * TICK, (0.04, 0.0, 0.0))
    assert drive.end.stamp_ns == 14 * TICK and drive.end.clear is None
    assert drive.on_tick(14 * TICK, (0.0, 0.0, 0.0)) is None     # a repeated tick


def test_the_clear_stop_is_decided_on_a_tick_with_the_time_left_from_it():
    watch = ClearWatch(ClearRule(distance=0.05, settle_time=0.1), 0.3)
    drive = TickDrive(start_ns=0, speed=0.3, duration_ns=40 * TICK, clear=watch)
    end = None
    for k in range(40):
        t = k * TICK
        x = 0.3 * t * 1e-9
        watch.on_distance(t * 1e-9, x)
        watch.on_state(t * 1e-9, 0.0, 0.1, 0.2, True)
        if drive.on_tick(t, (x, 0.0, 0.0)) == 0.0:
            end = k
            break
    assert end is not None and drive.end.clear is not None
    speed, left = drive.end.clear
    assert abs(speed - 0.3) < 1e-9 and abs(left - (40 - end) * TICK * 1e-9) < 1e-12


def test_a_clock_jump_between_two_ticks_ends_the_drive_as_aborted():
    """Was: a /clock jump of +1000 s ended the episode at once, recorded as a valid one
    (0.6 m of reward), and a jump back left it waiting with no command."""
    for jump, what in ((1000 * 10**9, "forward 1000.000 s"), (-30 * 10**9, "back 30.000 s")):
        drive = TickDrive(start_ns=0, speed=0.3, duration_ns=1200 * TICK,
                          clear=ClearWatch(ClearRule(), 0.3), max_gap_ns=10**9)
        t = 0
        for k in range(100):                       # 2.5 s of normal ticks
            t = 10**9 * 1000 + k * TICK
            assert drive.on_tick(t, (0.0075 * k, 0.0, 0.0)) == 0.3
        assert drive.on_tick(t + jump, (0.75, 0.0, 0.0)) == 0.0     # stop the rover
        assert drive.end is not None and drive.end.stamp_ns == t
        assert drive.end.aborted.startswith(f"the robot's clock jumped {what}")
        assert drive.on_tick(t + TICK, (0.76, 0.0, 0.0)) is None
    # without the check (max_gap_ns 0) a forward jump ends the drive as the duration says
    plain = TickDrive(start_ns=0, speed=0.3, duration_ns=1200 * TICK,
                      clear=ClearWatch(ClearRule(), 0.3))
    plain.on_tick(0, (0.0, 0.0, 0.0))
    assert plain.on_tick(1000 * 10**9, (0.6, 0.0, 0.0)) == 0.0 and plain.end.aborted is None
    # a slightly older tick (reordered, within the gap) is ignored, as before
    drive = TickDrive(start_ns=0, speed=0.3, duration_ns=1200 * TICK,
                      clear=ClearWatch(ClearRule(), 0.3), max_gap_ns=10**9)
    drive.on_tick(0, (0.0, 0.0, 0.0))
    drive.on_tick(2 * TICK, (0.0, 0.0, 0.0))
    assert drive.on_tick(TICK, (0.0, 0.0, 0.0)) is None and drive.end is None
