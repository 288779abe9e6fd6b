"""creps_ros.common.wire: bounded JSON and value checks raise InputError for any bad input."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from creps_ros.common.wire import (
    InputError,
    finite_vector,
    parse_json,
    unit_quaternion,
)
from test.fuzz import FUZZ, hostile_texts, json_values, nested


@pytest.mark.parametrize("text, why", [
    (nested(100_000), "more than 64 bytes"),
    ("é" * 40, "80 bytes"),
    ('{"x": ' + "1" * 5000 + "}", "more than 64 bytes"),
])
def test_size_is_checked_before_parsing(text, why):
    with pytest.raises(InputError, match=why):
        parse_json(text, max_bytes=64)


@pytest.mark.parametrize("text, why", [
    (nested(100_000), "nests too deeply"),          # RecursionError inside json
    (nested(9), "deeper than 8"),
    ('{"x": ' + "1" * 5000 + "}", "5000 digits"),   # CPython: ValueError (int limit)
    ('{"x": ' + "1" * 65 + "}", "65 digits"),
    ('{"x": NaN}', "NaN is not JSON"),
    ("[-Infinity]", "Infinity is not JSON"),
    ('{"x": 1', "not JSON"),
    ("\ud800", "not valid UTF-8"),                   # a lone surrogate
])
def test_every_parse_error_becomes_input_error(text, why):
    with pytest.raises(InputError, match=why):
        parse_json(text, max_bytes=10**6)


def test_non_text_is_refused():
    for value in (None, b"{}", 5, ["{}"]):
        with pytest.raises(InputError, match="not text"):
            parse_json(value, max_bytes=100)


def test_ordinary_documents_parse():
    doc = {"candidate_id": "it0-c1", "omega": [0.1, -2.0, 1e-300, 0, 5, 1e300]}
    assert parse_json(json.dumps(doc), max_bytes=4096) == doc
    assert parse_json(nested(8), max_bytes=100) == json.loads(nested(8))


def test_vectors_and_quaternions():
    assert finite_vector([1, 2.5, -3], 3, "v") == (1.0, 2.5, -3.0)
    for bad in ([1, 2], "abc", [1, "2", 3], [1, True, 3], [1, math.nan, 3], [10**400, 0, 0]):
        with pytest.raises(InputError):
            finite_vector(bad, 3, "v")
    assert unit_quaternion((0.0, 0.0, 0.0, 1.02)) == pytest.approx((0, 0, 0, 1))
    for bad in ((0, 0, 0, 0), (1e200, 0, 0, 1), (0, 0, 0, 1.2), (math.inf, 0, 0, 1)):
        with pytest.raises(InputError):
            unit_quaternion(bad)


@FUZZ
@given(st.one_of(hostile_texts, json_values.map(json.dumps)))
def test_parse_json_returns_a_bounded_document_or_raises_input_error(text):
    try:
        doc = parse_json(text, max_bytes=4096)
    except InputError:
        return
    json.dumps(doc)          # the result serialises again: no NaN, no deep nesting trouble
    str(doc)


@FUZZ
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4))
def test_unit_quaternion_is_a_unit_rotation_or_input_error(q):
    try:
        out = unit_quaternion(q)
    except InputError:
        return
    assert math.isclose(sum(v * v for v in out), 1.0, rel_tol=1e-9)
