"""What the learner reads from other nodes: a valid value or InputError, never anything else.

The messages are typed (creps_ros_interfaces ActivePolicy, UnsafeEvent): their fields
arrive as the right types, with any value: NaN, infinities, huge numbers, long strings."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from creps_ros.common.wire import InputError
from creps_ros.learning.inputs import ActivePolicy, parse_active_policy, parse_unsafe_event
from test.fuzz import FUZZ

OMEGA = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]
EVENT = {"time": 3.5, "episode_time": 1.25, "cause": "tip_over", "value": 1.2}

#: any float64 a message field can hold
hostile_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                           st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -0.0]))
#: any string a message field can hold: short, long, non-ASCII
hostile_strings = st.one_of(st.text(max_size=200),
                            st.integers(min_value=129, max_value=200_000).map(lambda n: "a" * n))


def test_the_controllers_message_parses():
    assert parse_active_policy("it0-c3", OMEGA) == ActivePolicy(
        "it0-c3", (0.5, 2.0, 0.3, 0.0, 0.0, -0.2))


@pytest.mark.parametrize("candidate_id, omega", [
    ("c", [1.0, 2.0, 3.0]),                                   # not 6 values
    ("c", [math.nan] + [0.0] * 5),
    ("c", [0.0] * 5 + [math.inf]),
    ("c", [-math.inf] * 6),
    ("x" * 129, OMEGA),
    (7, OMEGA),
    ("c", "abc"),
])
def test_unexpected_active_policies_raise_input_error(candidate_id, omega):
    with pytest.raises(InputError):
        parse_active_policy(candidate_id, omega)


def test_the_robots_event_parses():
    assert parse_unsafe_event(**EVENT) == EVENT


@pytest.mark.parametrize("change", [
    {"value": math.inf}, {"value": math.nan}, {"time": -math.inf}, {"episode_time": math.nan},
    {"cause": ""}, {"cause": "x" * 5000}, {"cause": 5},
])
def test_unexpected_events_raise_input_error(change):
    with pytest.raises(InputError):
        parse_unsafe_event(**dict(EVENT, **change))


@FUZZ
@given(hostile_strings, st.lists(hostile_floats, min_size=6, max_size=6))
def test_active_policy_parses_to_a_valid_policy_or_raises_input_error(candidate_id, omega):
    try:
        active = parse_active_policy(candidate_id, omega)
    except InputError:
        assert len(candidate_id) > 128 or not all(math.isfinite(v) for v in omega)
        return
    assert isinstance(active.candidate_id, str) and len(active.candidate_id) <= 128
    assert len(active.omega) == 6 and all(math.isfinite(v) for v in active.omega)


@FUZZ
@given(hostile_floats, hostile_floats, hostile_strings, hostile_floats)
def test_unsafe_event_parses_to_a_flat_serialisable_dict_or_raises_input_error(
        time, episode_time, cause, value):
    try:
        event = parse_unsafe_event(time, episode_time, cause, value)
    except InputError:
        return
    assert isinstance(event["cause"], str) and 0 < len(event["cause"]) <= 128
    assert all(math.isfinite(event[k]) for k in ("time", "episode_time", "value"))
    json.loads(json.dumps(event, allow_nan=False))
