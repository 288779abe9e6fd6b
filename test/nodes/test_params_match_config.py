"""Config YAML files and node parameter declarations do not drift apart."""

from __future__ import annotations

import importlib

import pytest
import yaml

from test.nodes.harness import REPO

NODES = ["flipper_controller", "safety_gate", "learner", "sim_rover"]


@pytest.mark.parametrize("node", NODES)
def test_yaml_keys_are_declared_and_in_range(node):
    specs = {s.name: s for s in importlib.import_module(f"creps_ros.nodes.{node}").PARAMS}
    doc = yaml.safe_load((REPO / "config" / f"{node}.yaml").read_text())
    values = doc[node]["ros__parameters"]
    assert set(values) == set(specs), "YAML and declarations differ"
    for name, value in values.items():
        assert specs[name].check(value) is None, specs[name].check(value)
        assert type(value) is type(specs[name].default) or isinstance(
            specs[name].default, list | tuple), f"{name}: YAML type differs from declaration"
        assert specs[name].description


def test_parameter_docs_are_current():
    from creps_ros.nodes.param_docs import render

    assert (REPO / "docs" / "parameters.md").read_text() == render(), (
        "docs/parameters.md is stale: python -m creps_ros.nodes.param_docs > docs/parameters.md")
