"""Read CREPS learning settings from the ``creps:`` section of a YAML file, and the rover
demo's run size and initial policy from its ``demo:`` section.

The YAML file (``config/creps.yaml``) is the one source of truth for learning
settings; the demo and (later) the learner node read it through these functions,
and unknown or mistyped keys are errors rather than silently ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from creps_ros.core.creps import SolverOptions
from creps_ros.core.search import CrepsSettings

POLICY_KINDS = ("gaussian", "importance_sampling")
EXECUTOR_KINDS = ("serial", "process", "ray")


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
    "constraint_priority": list,
    "limit_policy_kl": bool,
    "policy": str,
    "seed": int,
}
#: the constraints in the order the learner passes them to CREPS
CONSTRAINT_NAMES = ("safety", "within_limits")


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
        if kind is bool and not isinstance(raw, bool):
            raise ConfigError(f"{path}: creps.{key} must be true or false, got {raw!r}")
        if kind is list and (not isinstance(raw, list)
                             or sorted(map(str, raw)) != sorted(CONSTRAINT_NAMES)):
            raise ConfigError(f"{path}: creps.{key} must list each of {list(CONSTRAINT_NAMES)} "
                              f"once, most important first, got {raw!r}")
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
            n_samples=values["n_samples"], reuse_batches=values["reuse_batches"],
            limit_policy_kl=values["limit_policy_kl"],
            solver=SolverOptions(priority=tuple(CONSTRAINT_NAMES.index(str(name))
                                                for name in values["constraint_priority"])))
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return LearningConfig(settings=settings, n_iterations=values["n_iterations"],
                          policy=values["policy"], seed=values["seed"])


@dataclass(frozen=True)
class DemoConfig:
    """The rover demo's run: small enough for minutes on two cores (README "make demo").

    CREPS itself (epsilon, bounds, policy kind) comes from the ``creps:`` section; only
    what makes the demo a demo lives here."""

    n_iterations: int
    n_samples: int
    executor: str
    workers: int
    #: Obstacle preset name (``creps_ros.sim.obstacles``; checked where the simulator is).
    obstacle: str
    #: Initial upper-level Gaussian: mean and per-parameter standard deviation (diagonal).
    initial_mean: tuple[float, ...]
    initial_std: tuple[float, ...]
    seed: int


_DEMO_KEYS = {
    "n_iterations": int,
    "n_samples": int,
    "executor": str,
    "workers": int,
    "obstacle": str,
    "initial_mean": list,
    "initial_std": list,
    "seed": int,
}


def _check_numbers(path: Path, key: str, raw: object, n: int) -> tuple[float, ...]:
    if not isinstance(raw, list) or len(raw) != n:
        raise ConfigError(f"{path}: demo.{key} must be a list of {n} numbers, got {raw!r}")
    out = []
    for v in raw:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{path}: demo.{key} must hold finite numbers, got {v!r}")
        out.append(float(v))
    return tuple(out)


def load_demo_config(path: str | Path, n_params: int = 6) -> DemoConfig:
    """Parse and validate the ``demo:`` section; problems raise ConfigError naming the key."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: file not found") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("demo"), dict):
        raise ConfigError(f"{path}: expected a mapping with a 'demo:' section")
    section = doc["demo"]
    unknown = set(section) - set(_DEMO_KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown keys in 'demo': {sorted(unknown)}")
    missing = set(_DEMO_KEYS) - set(section)
    if missing:
        raise ConfigError(f"{path}: missing keys in 'demo': {sorted(missing)}")
    for key, kind in _DEMO_KEYS.items():
        raw = section[key]
        if kind is int and (isinstance(raw, bool) or not isinstance(raw, int)):
            raise ConfigError(f"{path}: demo.{key} must be an integer, got {raw!r}")
        if kind is str and not isinstance(raw, str):
            raise ConfigError(f"{path}: demo.{key} must be a string, got {raw!r}")
    for key in ("n_iterations", "n_samples", "workers"):
        if section[key] < 1:
            raise ConfigError(f"{path}: demo.{key} must be >= 1, got {section[key]}")
    if section["executor"] not in EXECUTOR_KINDS:
        raise ConfigError(f"{path}: demo.executor must be one of {EXECUTOR_KINDS}, "
                          f"got {section['executor']!r}")
    mean = _check_numbers(path, "initial_mean", section["initial_mean"], n_params)
    std = _check_numbers(path, "initial_std", section["initial_std"], n_params)
    if any(v <= 0 for v in std):
        raise ConfigError(f"{path}: demo.initial_std must be > 0, got {list(std)}")
    return DemoConfig(n_iterations=section["n_iterations"], n_samples=section["n_samples"],
                      executor=section["executor"], workers=section["workers"],
                      obstacle=section["obstacle"], initial_mean=mean, initial_std=std,
                      seed=section["seed"])
