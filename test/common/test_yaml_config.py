"""One set of rules for every YAML reader: no coercion, errors that name file and key."""

from __future__ import annotations

import pytest

from creps_ros.common.yaml_config import ConfigError, check_value, read_section, read_yaml


@pytest.mark.parametrize("raw, kind", [
    ("false", bool), (1, bool), (20.7, int), (True, int), ("3", float), (float("nan"), float),
    (True, float), ([1, "a"], tuple), (3, list), (3, str),
])
def test_values_of_the_wrong_kind_are_refused(raw, kind):
    with pytest.raises(ConfigError, match="f.yaml: s.k"):
        check_value("f.yaml: s.k", raw, kind)


def test_values_of_the_right_kind_pass():
    assert check_value("k", 3, float) == 3.0 and isinstance(check_value("k", 3, float), float)
    assert check_value("k", [1, 2.5], tuple) == (1.0, 2.5)
    assert check_value("k", False, bool) is False


def test_sections_name_unknown_and_missing_keys(tmp_path):
    doc = {"s": {"a": 1, "typo": 2}}
    with pytest.raises(ConfigError, match="unknown keys in 's'.*typo"):
        read_section("f.yaml", doc, "s", {"a": int})
    with pytest.raises(ConfigError, match="missing keys in 's'.*'b'"):
        read_section("f.yaml", {"s": {"a": 1}}, "s", {"a": int, "b": int})
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1,\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        read_yaml(bad)
    with pytest.raises(ConfigError, match="file not found"):
        read_yaml(tmp_path / "none.yaml")
