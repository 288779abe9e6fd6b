"""The replay benchmark's read-back and comparison (no processes, no timing): the figures
it prints come from these two functions."""

from __future__ import annotations

import math

import pytest
from creps_ros_interfaces.msg import ControllerState
from rclpy.serialization import serialize_message

from creps_ros.bag.writer import BagWriter
from creps_ros.bench.replay import STATE_TOPIC, compare, domain_id, main, policy_states


def write_states(path, rows) -> None:
    with BagWriter(path) as bag:
        handle = bag.add_topic(STATE_TOPIC, "creps_ros_interfaces/msg/ControllerState")
        for i, (pitch, height, front, rear, mode) in enumerate(rows):
            msg = ControllerState(pitch=pitch, height_ahead=height, front=front, rear=rear,
                                  mode=int(mode))
            msg.header.frame_id = "base_link"
            bag.write(handle, serialize_message(msg), (i + 1) * 1_000_000)


def test_policy_states_keep_the_first_state_per_pitch_while_the_policy_ran(tmp_path):
    write_states(tmp_path / "b", [
        (0.01, 0.0, 0.0, 0.0, 0.0),      # safe pose (policy not active): ignored
        (0.02, 0.1, 0.5, 0.0, 1.0),
        (0.02, 0.2, 0.6, 0.0, 1.0),      # the same IMU message again (watchdog repeat)
        (0.03, 0.1, 0.55, 0.01, 1.0),
    ])
    assert policy_states(tmp_path / "b") == {0.02: (0.1, 0.5, 0.0), 0.03: (0.1, 0.55, 0.01)}


def test_compare_counts_bit_identical_states_on_common_pitches():
    live = {0.1: (0.0, 0.5, 0.0), 0.2: (0.1, 0.6, 0.0), 0.3: (0.2, 0.7, 0.0),
            0.4: (0.2, 0.8, 0.0)}
    replayed = {0.1: (0.0, 0.5, 0.0), 0.2: (0.1, 0.6, 0.0), 0.3: (0.25, 0.9, 0.0),
                0.5: (0.0, 0.0, 0.0)}
    r = compare(live, replayed, 1.0)
    assert (r.live, r.replayed, r.common) == (4, 4, 3)
    assert r.identical == pytest.approx(2 / 3)
    assert r.front_p50 == 0.0 and r.front_p99 == pytest.approx(0.98 * 0.2)
    empty = compare(live, {}, 1.0)
    assert empty.common == 0 and math.isnan(empty.identical)


def test_domains_stay_clear_of_the_test_harness():
    assert {domain_id(n) for n in range(0, 500)} == set(range(170, 232))


def test_bad_options_are_refused():
    with pytest.raises(SystemExit):
        main(["--runs", "0"])
