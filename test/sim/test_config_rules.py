"""The simulator's YAML is read by the package's one set of rules (common.yaml_config)."""

from __future__ import annotations

import pytest

from creps_ros.common.yaml_config import ConfigError
from creps_ros.sim.config import load_config


@pytest.mark.parametrize("text, match", [
    ("episode:\n  duration: 20.7\n  early_termination: 'false'\n", "early_termination"),
    ("physics:\n  solver_iterations: 20.7\n", "solver_iterations"),
    ("episode:\n  duraton: 3.0\n", "unknown"),
])
def test_the_simulator_config_is_read_by_the_same_rules(tmp_path, text, match):
    path = tmp_path / "sim.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path)
