"""An experiment's design: the profiles of ``config/experiment.yaml`` (arms, initial
policies, seeds, budget) and the contextual part's, validated.

An :class:`Experiment`'s :meth:`~Experiment.key` is what a resumed directory must share
with the one that wrote it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from creps_ros.common.resources import config_path
from creps_ros.common.yaml_config import ConfigError, read_section, read_yaml
from creps_ros.core.policies import POLICY_KINDS
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.creps_config import load_learning_config
from creps_ros.sim.config import LEARNING_REWARDS

METHODS = ("creps", "cmaes")
PROFILE_KEYS = {"iterations": int, "samples": int, "seeds": int, "arms": list,
                "initial_policies": list}
ARM_KEYS = {"method": str, "policy": str, "min_safety": float}
INIT_KEYS = {"mean": tuple, "std": tuple}
CONTEXT_KEYS = {"obstacle": str, "heights": tuple, "eval_heights": tuple, "iterations": int,
                "samples": int, "seeds": int, "arm": str, "initial_policy": str,
                "fresh_samples": int}
#: the obstacles a context design can vary (the context s is its height)
CONTEXT_OBSTACLES = ("step",)


@dataclass(frozen=True)
class Arm:
    name: str
    method: str
    policy: str
    min_safety: float


@dataclass(frozen=True)
class ContextDesign:
    """The contextual part of a profile: the obstacle's height as the context s, drawn
    uniformly from ``heights`` per sample, against one context-free run per evaluation
    height; together the context-free runs get the contextual run's budget."""

    name: str
    obstacle: str
    heights: tuple[float, float]
    eval_heights: tuple[float, ...]
    iterations: int
    #: samples per iteration of the contextual run; each context-free run gets
    #: samples / len(eval_heights)
    samples: int
    seeds: int
    arm: Arm
    initial_policy: str
    mean: tuple[float, ...]
    std: tuple[float, ...]
    #: fresh samples per evaluation height of every final policy
    fresh_samples: int

    @property
    def free_samples(self) -> int:
        return self.samples // len(self.eval_heights)

    def key(self, model_id: str) -> dict[str, Any]:
        """What a resumed contextual part must share with the one that wrote it (more
        seeds may be added later, as for the arms)."""
        doc = {k: v for k, v in dataclasses.asdict(self).items() if k != "seeds"}
        return json.loads(json.dumps({**doc, "model": model_id}, default=str))

    def matches(self, stored: dict[str, Any], model_id: str | None) -> bool:
        """Whether ``stored`` (``DIR/context/experiment.json``) is this design's key;
        ``model_id`` None: the simulator model is not compared (a report alone)."""
        def strip(doc: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in doc.items()
                    if k != "seeds" and (model_id is not None or k != "model")}
        return strip(stored) == strip(self.key(model_id or ""))


@dataclass(frozen=True)
class Experiment:
    profile: str
    iterations: int
    samples: int
    seeds: int
    arms: tuple[Arm, ...]
    #: name -> (mean, std) of the initial Gaussian
    initial_policies: dict[str, tuple[tuple[float, ...], tuple[float, ...]]]
    settings: CrepsSettings
    #: the contextual part (None: the profile has none); not part of :meth:`key`, it keeps
    #: its own (``DIR/context/experiment.json``)
    context: ContextDesign | None = None
    #: the learning batches screen stalls (None: config/sim.yaml's cautious.screen_stalls)
    screen_stalls: bool | None = None
    #: how a learning sample earns its reward, ``paper`` or ``stop_at_unsafe`` (None:
    #: config/sim.yaml's cautious.learning_reward)
    learning_reward: str | None = None

    def key(self, model_id: str) -> dict[str, Any]:
        """What a resumed run must share with the one that wrote the directory: the
        profile, the CREPS settings and the simulator model (``model_id``). More seeds
        may be added later: each seed's runs are complete on their own."""
        settings = {k: v for k, v in dataclasses.asdict(self.settings).items()
                    if k != "n_samples"}
        return json.loads(json.dumps(
            {"profile": self.profile, "iterations": self.iterations, "samples": self.samples,
             "arms": [dataclasses.asdict(a) for a in self.arms],
             "initial_policies": {k: [list(m), list(s)]
                                  for k, (m, s) in self.initial_policies.items()},
             "settings": settings, "model": model_id,
             **({} if self.screen_stalls is None else {"screen_stalls": self.screen_stalls}),
             **({} if self.learning_reward is None
                else {"learning_reward": self.learning_reward})},
            default=str))


def load_experiment(profile: str, path: Path | None = None, arms: list[str] | None = None,
                    seeds: int | None = None) -> Experiment:
    """The profile of ``config/experiment.yaml`` (or ``path``), validated; ConfigError names
    the file and key of any problem."""
    path = Path(path or config_path("experiment.yaml"))
    doc = read_yaml(path)
    required = {"profiles", "initial_policies", "arms"}
    if not isinstance(doc, dict) or not required <= set(doc) <= required | {"contexts"}:
        raise ConfigError(f"{path}: expected the sections profiles, initial_policies, arms "
                          f"and optionally contexts")
    for section in sorted(set(doc)):
        if not isinstance(doc[section], dict) or not doc[section]:
            raise ConfigError(f"{path}: {section} must be a non-empty mapping")
    # every entry is checked, not only those this profile uses; a profile's `context`
    # (optional) names an entry of `contexts`
    raw_profiles = {name: dict(p) if isinstance(p, dict) else p
                    for name, p in doc["profiles"].items()}
    context_of = {name: p.pop("context", None) if isinstance(p, dict) else None
                  for name, p in raw_profiles.items()}
    # optional: earlier batches re-used with importance weights (config/creps.yaml's value
    # when absent), so an iteration can draw fewer new samples for the same update size
    reuse_of = {name: p.pop("reuse_batches", None) if isinstance(p, dict) else None
                for name, p in raw_profiles.items()}
    # optional: the learning batches stop a sample at its first stalled variant
    screen_of = {name: p.pop("screen_stalls", None) if isinstance(p, dict) else None
                 for name, p in raw_profiles.items()}
    # optional: how a learning sample earns its reward (the paper's: its whole episode)
    reward_of = {name: p.pop("learning_reward", None) if isinstance(p, dict) else None
                 for name, p in raw_profiles.items()}
    profiles = {name: read_section(path, raw_profiles, name, PROFILE_KEYS)
                for name in raw_profiles}
    arm_defs = {name: read_section(path, doc["arms"], name, ARM_KEYS) for name in doc["arms"]}
    init_defs = {name: read_section(path, doc["initial_policies"], name, INIT_KEYS)
                 for name in doc["initial_policies"]}
    if profile not in profiles:
        raise ConfigError(f"{path}: unknown profile {profile!r}; profiles: "
                          f"{', '.join(map(str, profiles))}")
    for pname, prof in profiles.items():
        for key in ("iterations", "samples", "seeds"):
            if prof[key] < 1 or (key == "samples" and prof[key] < 2):
                raise ConfigError(f"{path}: profiles.{pname}.{key} is too small: {prof[key]}")
        for key, known in (("arms", arm_defs), ("initial_policies", init_defs)):
            names = [str(x) for x in prof[key]]
            _check_names(path, f"profiles.{pname}.{key}", names, known)
    for pname, reuse in reuse_of.items():
        if reuse is not None and (isinstance(reuse, bool) or not isinstance(reuse, int)
                                  or reuse < 0):
            raise ConfigError(f"{path}: profiles.{pname}.reuse_batches must be an integer "
                              f">= 0, got {reuse!r}")
    for pname, screen in screen_of.items():
        if screen is not None and not isinstance(screen, bool):
            raise ConfigError(f"{path}: profiles.{pname}.screen_stalls must be true or false, "
                              f"got {screen!r}")
    for pname, mode in reward_of.items():
        if mode is not None and mode not in LEARNING_REWARDS:
            raise ConfigError(f"{path}: profiles.{pname}.learning_reward must be one of "
                              f"{', '.join(LEARNING_REWARDS)}, got {mode!r}")
    prof = profiles[profile]
    if seeds is not None and seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    arm_names = arms or [str(a) for a in prof["arms"]]
    _check_names(path, "--arms", arm_names, arm_defs)
    arm_list = []
    for name in arm_names:
        a = arm_defs[name]
        if a["method"] not in METHODS:
            raise ConfigError(f"{path}: arms.{name}.method must be one of {METHODS}")
        if a["policy"] not in POLICY_KINDS or (a["method"] == "cmaes"
                                               and a["policy"] != "gaussian"):
            raise ConfigError(f"{path}: arms.{name}.policy {a['policy']!r} does not fit "
                              f"method {a['method']}")
        if not 0.0 <= a["min_safety"] <= 1.0:
            raise ConfigError(f"{path}: arms.{name}.min_safety must be in [0, 1]")
        arm_list.append(Arm(name, a["method"], a["policy"], float(a["min_safety"])))
    for name, v in init_defs.items():
        if len(v["mean"]) != 6 or len(v["std"]) != 6 or min(v["std"]) <= 0:
            raise ConfigError(f"{path}: initial_policies.{name}: mean and std need 6 values, "
                              f"std > 0")
    inits = {name: (tuple(init_defs[name]["mean"]), tuple(init_defs[name]["std"]))
             for name in map(str, prof["initial_policies"])}
    settings = load_learning_config(config_path("creps.yaml")).settings
    if reuse_of[profile] is not None:
        settings = dataclasses.replace(settings, reuse_batches=int(reuse_of[profile]))
    contexts = {name: _context_design(path, doc.get("contexts", {}), name, arm_defs,
                                      init_defs) for name in doc.get("contexts", {})}
    for pname, cname in context_of.items():
        if cname is not None and cname not in contexts:
            raise ConfigError(f"{path}: profiles.{pname}.context: unknown {cname!r}; known: "
                              f"{', '.join(map(str, contexts)) or 'none'}")
    return Experiment(profile, prof["iterations"], prof["samples"],
                      seeds if seeds is not None else prof["seeds"], tuple(arm_list), inits,
                      settings, contexts.get(context_of[profile]), screen_of[profile],
                      reward_of[profile])


def _context_design(path: Path, section: dict, name: str, arm_defs: dict,
                    init_defs: dict) -> ContextDesign:
    c = read_section(path, section, name, CONTEXT_KEYS)
    where = f"{path}: contexts.{name}"
    if c["obstacle"] not in CONTEXT_OBSTACLES:
        raise ConfigError(f"{where}.obstacle must be one of {CONTEXT_OBSTACLES}")
    heights = c["heights"]
    if len(heights) != 2 or not 0.0 < heights[0] < heights[1]:
        raise ConfigError(f"{where}.heights must be [low, high] with 0 < low < high [m]")
    evals = c["eval_heights"]
    if not evals or any(not heights[0] <= h <= heights[1] for h in evals) \
            or len(set(evals)) != len(evals):
        raise ConfigError(f"{where}.eval_heights must be distinct heights inside heights")
    if len({round(h * 1000) for h in evals}) != len(evals):
        raise ConfigError(f"{where}.eval_heights must differ by at least 1 mm (each names a "
                          f"run directory in mm)")
    if c["samples"] % len(evals) or c["samples"] // len(evals) < 2:
        raise ConfigError(f"{where}.samples must be a multiple of the {len(evals)} "
                          f"evaluation heights, at least 2 per height (each context-free "
                          f"run gets samples / heights)")
    for key in ("iterations", "seeds", "fresh_samples"):
        if c[key] < 1:
            raise ConfigError(f"{where}.{key} must be >= 1")
    # each run's verdict seeds lie in a range of 10**4, each height's fresh ones in 10**3
    if c["iterations"] * c["samples"] > 10**4 or c["fresh_samples"] > 10**3:
        raise ConfigError(f"{where}: at most 10000 samples per run (iterations x samples) "
                          f"and 1000 fresh_samples")
    arm = arm_defs.get(c["arm"])
    if arm is None or arm["method"] != "creps" or arm["policy"] != "gaussian":
        raise ConfigError(f"{where}.arm must name a CREPS arm with the gaussian policy "
                          f"(the linear-Gaussian policy takes the context), got {c['arm']!r}")
    if not 0.0 <= arm["min_safety"] <= 1.0:
        raise ConfigError(f"{path}: arms.{c['arm']}.min_safety must be in [0, 1]")
    init = init_defs.get(c["initial_policy"])
    if init is None:
        raise ConfigError(f"{where}.initial_policy: unknown {c['initial_policy']!r}")
    return ContextDesign(
        name, c["obstacle"], (float(heights[0]), float(heights[1])),
        tuple(float(h) for h in evals), c["iterations"], c["samples"], c["seeds"],
        Arm(c["arm"], arm["method"], arm["policy"], float(arm["min_safety"])),
        c["initial_policy"], tuple(init["mean"]), tuple(init["std"]), c["fresh_samples"])


def _check_names(path: Path, where: str, names: list[str], known: dict) -> None:
    if not names:
        raise ConfigError(f"{path}: {where} is empty")
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: {where} names one entry twice: {names}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"{path}: {where}: unknown {unknown}; known: "
                          f"{', '.join(map(str, known))}")


# ----------------------------------------------------------------------------- one run
