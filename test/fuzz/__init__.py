"""Hostile input for the property tests: what anyone on the DDS domain can send.

By target:

* this module: the hypothesis settings of the property tests (:data:`FUZZ`) and JSON
  documents (policy files, certificates' wire form, ``UnsafeEvent`` text);
* :mod:`test.fuzz.typed`: field values of typed messages (creps_ros_interfaces).

Sizes stay small in the property tests (a few hundred examples per test at most, short
strings) so the suite stays fast; the huge cases (100k-deep nesting, 5000-digit
integers) are unit tests of their own.
"""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

#: settings of the property tests: modest example counts, no deadline (a loaded machine)
FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])

#: numbers a JSON document may hold, including the unexpected ones
numbers = st.one_of(
    st.integers(min_value=-10, max_value=10),
    st.integers(),
    st.integers(min_value=10**300, max_value=10**320),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -0.0, 1e308, -1e308, 5e-324, 1e200]),
)

#: any JSON value (NaN and Infinity included, as Python's json writes them)
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20)),
    lambda children: st.one_of(st.lists(children, max_size=8),
                               st.dictionaries(st.text(max_size=12), children, max_size=6)),
    max_leaves=24,
)


def _dumps(value: Any) -> str:
    return json.dumps(value)


def nested(depth: int) -> str:
    """A list nested ``depth`` deep."""
    return "[" * depth + "]" * depth


#: text that is not what a subscriber expects: garbage, other JSON, deep nesting,
#: long integers, oversized, non-ASCII
hostile_texts = st.one_of(
    st.text(max_size=200),
    json_values.map(_dumps),
    st.integers(min_value=1, max_value=3000).map(nested),
    st.integers(min_value=1, max_value=3000).map(lambda n: '{"a":' * n + "1" + "}" * n),
    st.integers(min_value=4000, max_value=6000).map(lambda n: '{"x": ' + "9" * n + "}"),
    st.integers(min_value=4000, max_value=9000).map(lambda n: json.dumps({"x": "a" * n})),
    st.text(alphabet=st.characters(min_codepoint=0x80), min_size=1, max_size=50),
)


def mutations(base: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    """``base`` with one key replaced by any JSON value, deleted, or a key added:
    well-formed documents with unexpected content."""
    keys = sorted(base)

    def replace(kv: tuple[str, Any]) -> dict[str, Any]:
        out = dict(base)
        out[kv[0]] = kv[1]
        return out

    def delete(k: str) -> dict[str, Any]:
        return {key: v for key, v in base.items() if key != k}

    return st.one_of(
        st.tuples(st.sampled_from(keys), json_values).map(replace),
        st.sampled_from(keys).map(delete),
        st.tuples(st.text(max_size=8), json_values).map(replace),
    )
