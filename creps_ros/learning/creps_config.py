"""Read CREPS learning settings from the ``creps:`` section of a YAML file, and the rover
demo's run size and initial policy from its ``demo:`` section.

The YAML file (``config/creps.yaml``) is the one source of truth for learning
settings; the demo and (later) the learner node read it through these functions,
and unknown or mistyped keys are errors rather than silently ignored.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from creps_ros.common.yaml_config import ConfigError, read_section, read_yaml
from creps_ros.core.creps import SolverOptions
from creps_ros.core.policies import POLICY_KINDS
from creps_ros.core.search import CrepsSettings
from creps_ros.core.task import CONSTRAINT_NAMES

EXECUTOR_KINDS = ("serial", "process", "ray")


#: ``small_batch_update`` values: the phases whose updates use the update of small noisy
#: batches (a refit relative to the current policy and a noise floor for eta)
SMALL_BATCH_PHASES = ("none", "real", "both")


@dataclass(frozen=True)
class LearningConfig:
    #: the simulation phase's settings
    settings: CrepsSettings
    n_iterations: int
    policy: str
    seed: int
    #: the real phase's settings (``settings`` with the small-batch update where it applies)
    real_settings: CrepsSettings | None = None
    #: the real phase estimates the episode-reward noise from each batch's crossing rewards
    #: (``reward_noise: 0`` with the small-batch update on in the real phase)
    noise_from_crossings: bool = False


_KEYS = {
    "epsilon": float,
    "min_expected_safety": float,
    "min_expected_within_limits": float,
    "n_samples": int,
    "n_iterations": int,
    "reuse_batches": int,
    "constraint_priority": list,
    "limit_policy_kl": bool,
    "small_batch_update": str,
    "reward_noise": float,
    "noise_shift": float,
    "policy": str,
    "seed": int,
}


def load_learning_config(path: str | Path) -> LearningConfig:
    """Parse and validate; every problem raises ConfigError naming file and key."""
    path = Path(path)
    values = read_section(path, read_yaml(path), "creps", _KEYS)
    if sorted(map(str, values["constraint_priority"])) != sorted(CONSTRAINT_NAMES):
        raise ConfigError(f"{path}: creps.constraint_priority must list each of "
                          f"{list(CONSTRAINT_NAMES)} once, most important first, "
                          f"got {values['constraint_priority']!r}")
    if values["policy"] not in POLICY_KINDS:
        raise ConfigError(f"{path}: creps.policy must be one of {POLICY_KINDS}, "
                          f"got {values['policy']!r}")
    if values["n_iterations"] < 1:
        raise ConfigError(f"{path}: creps.n_iterations must be >= 1")
    phases = values["small_batch_update"]
    if phases not in SMALL_BATCH_PHASES:
        raise ConfigError(f"{path}: creps.small_batch_update must be one of "
                          f"{SMALL_BATCH_PHASES}, got {phases!r}")
    try:
        settings = CrepsSettings(
            epsilon=values["epsilon"],
            min_expected=(values["min_expected_safety"], values["min_expected_within_limits"]),
            n_samples=values["n_samples"], reuse_batches=values["reuse_batches"],
            limit_policy_kl=values["limit_policy_kl"],
            solver=SolverOptions(priority=tuple(CONSTRAINT_NAMES.index(str(name))
                                                for name in values["constraint_priority"])))
        small = dataclasses.replace(settings, relative_refit=True,
                                    reward_noise=values["reward_noise"],
                                    noise_shift=values["noise_shift"])
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return LearningConfig(settings=small if phases == "both" else settings,
                          n_iterations=values["n_iterations"], policy=values["policy"],
                          seed=values["seed"],
                          real_settings=settings if phases == "none" else small,
                          noise_from_crossings=phases != "none"
                          and values["reward_noise"] == 0)


@dataclass(frozen=True)
class DemoConfig:
    """The rover learn run's size: small enough for minutes on two cores (docs/demo.md).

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
    "initial_mean": tuple,
    "initial_std": tuple,
    "seed": int,
}


def load_demo_config(path: str | Path, n_params: int = 6) -> DemoConfig:
    """Parse and validate the ``demo:`` section; problems raise ConfigError naming the key."""
    path = Path(path)
    section = read_section(path, read_yaml(path), "demo", _DEMO_KEYS)
    for key in ("n_iterations", "n_samples", "workers"):
        if section[key] < 1:
            raise ConfigError(f"{path}: demo.{key} must be >= 1, got {section[key]}")
    if section["executor"] not in EXECUTOR_KINDS:
        raise ConfigError(f"{path}: demo.executor must be one of {EXECUTOR_KINDS}, "
                          f"got {section['executor']!r}")
    mean, std = section["initial_mean"], section["initial_std"]
    for key, values in (("initial_mean", mean), ("initial_std", std)):
        if len(values) != n_params:
            raise ConfigError(f"{path}: demo.{key} must be a list of {n_params} numbers, "
                              f"got {list(values)}")
    if any(v <= 0 for v in std):
        raise ConfigError(f"{path}: demo.initial_std must be > 0, got {list(std)}")
    return DemoConfig(n_iterations=section["n_iterations"], n_samples=section["n_samples"],
                      executor=section["executor"], workers=section["workers"],
                      obstacle=section["obstacle"], initial_mean=mean, initial_std=std,
                      seed=section["seed"])
