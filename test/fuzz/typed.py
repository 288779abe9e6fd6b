"""Hypothesis strategies for hostile field values of typed messages (creps_ros_interfaces).

A typed message from anyone on the DDS domain has the right field types but any values:
non-finite or huge floats, empty, long or non-ASCII strings, wrong or malformed MACs.
:func:`field_mutations` replaces one field of a good value (a frozen dataclass of a
message's fields) with such a value.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hypothesis import strategies as st

#: float64 field values, the unexpected ones included
hostile_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 5e-324,
                     -0.0]),
)

#: string field values: empty, short, long (over the 128-character limit), non-ASCII
hostile_strings = st.one_of(
    st.text(max_size=40),
    st.integers(min_value=129, max_value=20_000).map(lambda n: "x" * n),
    st.text(alphabet=st.characters(min_codepoint=0x80), min_size=1, max_size=200),
    st.sampled_from(["", "safe", "unsafe", "rejected", "creps_ros.certificate"]),
)

#: MAC field values: none of them the right MAC for the message (64 hex digits, wrong;
#: upper case; too short or long; not hex; empty)
hostile_macs = st.one_of(
    st.text(alphabet="0123456789abcdef", min_size=64, max_size=64),
    st.text(alphabet="0123456789ABCDEF", min_size=64, max_size=64),
    st.text(alphabet="0123456789abcdef", max_size=130),
    hostile_strings,
)

#: float64 sequences: right or wrong length, hostile values
hostile_vectors = st.lists(hostile_floats, max_size=12)


def field_mutations(base: Any, values: dict[str, st.SearchStrategy]) -> st.SearchStrategy:
    """``base`` (a dataclass) with one of the fields in ``values`` replaced by a value
    drawn from its strategy."""
    return st.one_of(*[
        strategy.map(lambda v, name=name: dataclasses.replace(base, **{name: v}))
        for name, strategy in values.items()])
