from pathlib import Path

import pytest

from creps_ros.sim.config import SimConfig, default_config_path, load_config


def test_yaml_matches_the_dataclass_defaults() -> None:
    # The reference outcomes were derived with these values; the two must not drift apart.
    path = default_config_path()
    assert path is not None and path.name == "sim.yaml"
    assert load_config(path) == SimConfig()


def test_unknown_key_is_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "sim.yaml"
    bad.write_text("rover:\n  wheel_radus: 0.1\n")
    with pytest.raises(ValueError, match="wheel_radus"):
        load_config(bad)


def test_replace_changes_only_the_named_field() -> None:
    cfg = SimConfig().replace(terrain={"kind": "step", "step_height": 0.1})
    assert cfg.terrain.kind == "step" and cfg.terrain.step_height == 0.1
    assert cfg.rover == SimConfig().rover
