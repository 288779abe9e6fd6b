"""Times, durations and named constraint values as messages, and back."""

from __future__ import annotations

import math

import pytest
from creps_ros_interfaces.msg import ConstraintValue
from rclpy.serialization import deserialize_message, serialize_message

from creps_ros.common.stamps import seconds_of
from creps_ros.common.wire import InputError
from creps_ros.nodes.fields import (
    constraint_msgs,
    constraint_vector,
    duration_msg,
    time_msg,
    time_msg_ns,
)


def test_times_and_durations_keep_their_definitions_ranges():
    assert time_msg(1.5).sec == 1 and time_msg(1.5).nanosec == 500_000_000
    assert time_msg(-3.0).sec == 0 and time_msg(math.nan).sec == 0   # Time has no sign
    assert time_msg_ns(10**30).sec == 2**31 - 1                       # int32 seconds
    d = duration_msg(-1.7)
    assert (d.sec, d.nanosec) == (-2, 300_000_000) and seconds_of(d) == -1.7
    assert duration_msg(1e30).sec == 2**31 - 1 and duration_msg(-1e30).sec == -(2**31)
    back = deserialize_message(serialize_message(duration_msg(3.25)), type(d))
    assert seconds_of(back) == 3.25


def test_constraint_values_are_named_in_crepss_order():
    msgs = constraint_msgs([1.0, 0.85])
    assert [(m.name, m.value) for m in msgs] == [(ConstraintValue.SAFETY, 1.0),
                                                 (ConstraintValue.WITHIN_LIMITS, 0.85)]
    assert constraint_vector(reversed(msgs)) == [1.0, 0.85]         # any order in
    assert constraint_msgs([]) == [] and constraint_vector([]) == []
    with pytest.raises(ValueError, match="3 constraint values for 2"):
        constraint_msgs([1.0, 1.0, 1.0])


@pytest.mark.parametrize("names,match", [
    (["safety", "safety"], "twice"), (["safety"], "without within_limits"),
    (["safety", "speed"], "unknown constraint 'speed'")])
def test_named_values_that_do_not_read_are_refused(names, match):
    with pytest.raises(InputError, match=match):
        constraint_vector([ConstraintValue(name=n, value=1.0) for n in names])


def test_a_time_just_below_a_second_rounds_up_to_it():
    # was (sim_rover's own stamp): the nanoseconds wrapped to 0 and the second stayed, a
    # stamp one second in the past
    t = time_msg(0.9999999999)
    assert (t.sec, t.nanosec) == (1, 0)
    t = time_msg(41.99999999996)
    assert (t.sec, t.nanosec) == (42, 0)
