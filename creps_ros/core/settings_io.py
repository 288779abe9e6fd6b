"""Read CREPS learning settings from the ``creps:`` section of a YAML file.

The YAML file (``config/creps.yaml``) is the one source of truth for learning
settings; the demo and (later) the learner node read it through this function,
and unknown or mistyped keys are errors rather than silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from creps_ros.core.search import CrepsSettings

POLICY_KINDS = ("gaussian", "importance_sampling")


class ConfigError(ValueError):
    """A configuration file is missing, malformed or has invalid values."""


@dataclass(frozen=True)
class LearningConfig:
    settings: CrepsSettings
    n_iterations: int
    policy: str
    seed: int


_KEYS = {
    "epsilon": float,
    "min_expected_safety": float,
    "min_expected_within_limits": float,
    "n_samples": int,
    "n_iterations": int,
    "reuse_batches": int,
    "policy": str,
    "seed": int,
}


def load_learning_config(path: str | Path) -> LearningConfig:
    """Parse and validate; every problem raises ConfigError naming file and key."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: file not found") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("creps"), dict):
        raise ConfigError(f"{path}: expected a mapping with a 'creps:' section")
    section = doc["creps"]
    unknown = set(section) - set(_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown keys in 'creps': {sorted(unknown)}")
    missing = set(_KEYS) - set(section)
    if missing:
        raise ConfigError(f"{path}: missing keys in 'creps': {sorted(missing)}")
    values = {}
    for key, kind in _KEYS.items():
        raw = section[key]
        if kind is int and (isinstance(raw, bool) or not isinstance(raw, int)):
            raise ConfigError(f"{path}: creps.{key} must be an integer, got {raw!r}")
        if kind is float and (isinstance(raw, bool) or not isinstance(raw, int | float)):
            raise ConfigError(f"{path}: creps.{key} must be a number, got {raw!r}")
        if kind is str and not isinstance(raw, str):
            raise ConfigError(f"{path}: creps.{key} must be a string, got {raw!r}")
        values[key] = kind(raw)
    if values["policy"] not in POLICY_KINDS:
        raise ConfigError(f"{path}: creps.policy must be one of {POLICY_KINDS}, "
                          f"got {values['policy']!r}")
    if values["n_iterations"] < 1:
        raise ConfigError(f"{path}: creps.n_iterations must be >= 1")
    try:
        settings = CrepsSettings(
            epsilon=values["epsilon"],
            min_expected=(values["min_expected_safety"], values["min_expected_within_limits"]),
            n_samples=values["n_samples"], reuse_batches=values["reuse_batches"])
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return LearningConfig(settings=settings, n_iterations=values["n_iterations"],
                          policy=values["policy"], seed=values["seed"])
