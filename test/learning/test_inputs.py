"""What the learner reads from other nodes: a valid value or InputError, never anything else."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from creps_ros.common.wire import InputError
from creps_ros.learning.inputs import ActivePolicy, parse_active_policy, parse_unsafe_event
from test.fuzz import FUZZ, hostile_texts, mutations

ACTIVE = {"candidate_id": "it0-c3", "omega": [0.5, 2.0, 0.3, 0.0, 0.0, -0.2],
          "model_id": "m", "activated_at": 12.5}
EVENT = {"time": 3.5, "episode_time": 1.25, "cause": "tip_over", "value": 1.2}


def test_the_controllers_message_parses():
    assert parse_active_policy(json.dumps(ACTIVE)) == ActivePolicy(
        "it0-c3", (0.5, 2.0, 0.3, 0.0, 0.0, -0.2))


@pytest.mark.parametrize("text", [
    "5", "null", "[]",
    json.dumps({"candidate_id": "c"}),                                  # no omega
    json.dumps({"candidate_id": "c", "omega": "abc"}),
    json.dumps({"candidate_id": "c", "omega": [1, 2, 3]}),
    json.dumps({"candidate_id": 7, "omega": [0] * 6}),
    '{"candidate_id": "c", "omega": [' + "9" * 400 + ", 0, 0, 0, 0, 0]}",
    '{"candidate_id": "c", "omega": ' + "[" * 100_000 + "]" * 100_000 + "}",
    "x" * 5000,
])
def test_unexpected_active_policies_raise_input_error(text):
    with pytest.raises(InputError):
        parse_active_policy(text)


def test_the_robots_event_parses():
    assert parse_unsafe_event(json.dumps(EVENT)) == EVENT


@pytest.mark.parametrize("text", [
    '{"cause": "tip_over", "value": ' + "1" * 5000 + "}",
    '{"cause": "tip_over", "value": ' + "1" * 300 + "}",
    '{"cause": "tip_over", "detail": {"a": [1]}}',
    '{"time": 1.0}', '{"cause": 5}', "[1]", "[" * 100_000,
])
def test_unexpected_events_raise_input_error(text):
    with pytest.raises(InputError):
        parse_unsafe_event(text)


@FUZZ
@given(st.one_of(hostile_texts, mutations(ACTIVE).map(json.dumps)))
def test_active_policy_parses_to_a_valid_policy_or_raises_input_error(text):
    try:
        active = parse_active_policy(text)
    except InputError:
        return
    assert isinstance(active.candidate_id, str) and len(active.candidate_id) <= 128
    assert len(active.omega) == 6 and all(math.isfinite(v) for v in active.omega)


@FUZZ
@given(st.one_of(hostile_texts, mutations(EVENT).map(json.dumps)))
def test_unsafe_event_parses_to_a_flat_serialisable_dict_or_raises_input_error(text):
    try:
        event = parse_unsafe_event(text)
    except InputError:
        return
    assert isinstance(event["cause"], str)
    assert all(v is None or isinstance(v, (bool, str, float)) for v in event.values())
    json.loads(json.dumps(event, allow_nan=False))
