"""``python -m creps_ros experiment``: the paper's simulation-phase experiment, resumable.

    python -m creps_ros experiment --profile quick|paper|full --out DIR [--arms A,B] [--seeds N]
        [--executor serial|process|ray] [--workers N] [--ray-address ADDR] [--motion N]
        [--no-context] [--report]

Runs every arm x initial policy x seed of the profile (``config/experiment.yaml``) on the
rover simulator, each sample judged as the safety gate judges a candidate: over every
cautious variant, safe only if safe in all, its reward the worst variant's (the learner's
``CautiousEvaluator``, a stop at the first unsafe variant). The budget is the same for
every arm: ``samples`` per iteration; the trajectories actually simulated (variant
rollouts) are counted as well, and ``samples x variants`` is the paper's count.

Arms: ``creps_gauss``, ``creps_is`` (CREPS with the Gaussian or the importance-sampling
upper-level policy, expected safety >= 0.8), ``reps`` (the same code, safety bound 0), and
``cmaes`` (pycma, safety by its augmented-Lagrangian constraint handling, per sample).

Resumable: after each iteration a run's whole state (search object, random streams, the
evaluator's seed counter and wave order, the history) is written atomically to
``DIR/<arm>/<initial policy>/seed<k>/state.pkl``; started again with the same ``--out``
and options, a run continues after its last finished iteration with the same results as
an uninterrupted one. When a run has finished its iterations, its final policy is judged
on fresh samples (new start offsets) and on models drawn inside the gate's ranges, and
saved to ``DIR/policies/<arm>_<initial policy>_seed<k>.json``. ``DIR/report.md`` (read it
first: the table and a verdict on each of the paper's claims), ``DIR/summary.md``,
``DIR/summary.json``, ``DIR/fig4_safety.png``, ``DIR/fig5_reward.png`` (batch mean safety
and reward against simulated trajectories, mean over seeds) and ``DIR/history/`` (every
sample) are rewritten after every iteration
(:mod:`creps_ros.cli.experiment_report`).

When every run has finished, the motion of the final policies is compared with the
hand-made climbing reference (the paper's Fig. 6): ``--motion`` rollouts per arm and
initial policy in the nominal model, cycling through the seeds' final means, and as many
of the reference; ``DIR/motion.json``, ``DIR/fig6_histograms.png`` (histograms of base
acceleration and pitch) and a table in ``DIR/summary.md``.

A profile with a ``context`` then runs its contextual part (the step height as context,
:mod:`creps_ros.cli.experiment_context`) before the motion comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import sys
import time
import warnings
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from creps_ros.cli.experiment_report import CROSSED_REWARD, run_name, write_report
from creps_ros.common.fileio import atomic_write_text
from creps_ros.common.resources import config_path
from creps_ros.common.yaml_config import ConfigError, read_section, read_yaml
from creps_ros.core.policies import POLICY_KINDS, initial_policy
from creps_ros.core.search import ConstrainedREPS, CrepsSettings
from creps_ros.learning.config import EXECUTOR_KINDS, load_learning_config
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
STATE_FORMAT = "creps_ros.experiment_run"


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


class _Randn:
    """pycma's normal draws from a run's own Generator (pycma's default is numpy's global
    one, which any other code could move); picklable with its state."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


class _CmaesSearch:
    """CMA-ES as the experiment drives it: ask a batch, tell the batch's outcomes."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, samples: int, seed: int,
                 min_safety: float, min_within: float) -> None:
        with warnings.catch_warnings():  # an optional archive package pycma can use
            warnings.filterwarnings("ignore", message=".*moarchiving.*")
            import cma

            self.es = cma.CMAEvolutionStrategy(
                list(mean), 1.0, {"popsize": samples, "CMA_stds": list(std),
                                  "seed": seed + 1, "randn": _Randn(seed),
                                  "verbose": -9, "tolstagnation": 0, "tolfun": 0,
                                  "tolx": 0})
            self._outcomes: dict[bytes, tuple[float, float, float]] = {}
            self.bounds = (min_safety, min_within)
            # No log files: pycma's augmented Lagrangian makes ./outcmaes/ when it is
            # created (its loggers exist before `logging` can be set) and writes there
            # every iteration unless logging=0. Its module's documented switch is the
            # _Logger name; it is swapped only while the (otherwise lazy) object is made.
            import cma.constraints_handler as handler

            self.al = cma.ConstrainedFitnessAL(self._f, self._g, dimension=len(mean),
                                               archives=False, logging=0)
            real_logger = handler._Logger
            handler._Logger = cma.logger.LoggerDummy
            try:
                _ = self.al.al
            finally:
                handler._Logger = real_logger

    def _f(self, x: Any) -> float:
        return -self._outcomes[np.asarray(x, float).tobytes()][0]

    def _g(self, x: Any) -> list[float]:
        _, safe, within = self._outcomes[np.asarray(x, float).tobytes()]
        return [self.bounds[0] - safe, self.bounds[1] - within]

    def ask(self) -> np.ndarray:
        return np.array(self.es.ask(), dtype=float)

    def tell(self, xs: np.ndarray, rewards: np.ndarray, cons: np.ndarray) -> None:
        self._outcomes = {x.tobytes(): (float(r), float(c[0]), float(c[1]))
                          for x, r, c in zip(xs, rewards, cons, strict=True)}
        self.es.tell(list(xs), [self.al(x) for x in xs])
        self.al.update(self.es)

    def mean(self) -> np.ndarray:
        return np.asarray(self.es.mean, dtype=float)

    def std(self) -> np.ndarray:
        return np.asarray(self.es.sigma * self.es.sigma_vec.scaling
                          * np.sqrt(np.diag(self.es.C)), dtype=float)

    def cov(self) -> np.ndarray:
        """The search distribution's covariance: sigma^2 D C D (D: pycma's scaling)."""
        d = np.asarray(self.es.sigma_vec.scaling, dtype=float) * np.ones(len(self.es.mean))
        return float(self.es.sigma) ** 2 * (d[:, None] * np.asarray(self.es.C) * d[None, :])


def _new_state(exp: Experiment, arm: Arm, init: str, seed: int) -> dict[str, Any]:
    mean, std = (np.asarray(v, float) for v in exp.initial_policies[init])
    # common random numbers: the CREPS arms of one seed and initial policy draw from the
    # same stream (the same first batch; CMA-ES has its own from the same seed) and the
    # evaluator gives every arm the same start offsets
    run_seed = [seed, zlib.crc32(init.encode())]
    if arm.method == "creps":
        settings = dataclasses.replace(
            exp.settings, n_samples=exp.samples,
            min_expected=(arm.min_safety, *exp.settings.min_expected[1:]))
        search: Any = ConstrainedREPS(initial_policy(arm.policy, mean, std), settings,
                                      np.random.default_rng(run_seed))
    else:
        search = _CmaesSearch(mean, std, exp.samples, int(np.random.default_rng(
            run_seed).integers(2**31 - 1)), arm.min_safety, exp.settings.min_expected[1])
    return {"format": STATE_FORMAT, "search": search, "history": [], "trajectories": 0,
            # the verdicts' start offsets: a range of seeds per run seed
            "evaluator": {"batch_seed": 10**6 * seed, "failures": None}}


def run_iteration(state: dict[str, Any], arm: Arm, evaluator: Any,
                  terrain: Callable[[Any], dict[str, Any]] | None = None,
                  screen_stalls: bool | None = None,
                  learning_reward: str | None = None) -> dict[str, Any]:
    """One iteration of one run: sample, judge every sample cautiously, update.

    ``terrain``: the obstacle of each candidate (CREPS arms), from its context or fixed;
    None: the evaluator's own.  ``screen_stalls``, ``learning_reward``: see
    ``CautiousEvaluator.evaluate_batch`` (None: the model's setting)."""
    search = state["search"]
    ev = state["evaluator"]
    evaluator.restore({"batch_seed": ev["batch_seed"],
                       "failures": ev["failures"] or [0] * evaluator.n_variants})
    t0 = time.perf_counter()
    contexts: list[Any] = []
    terrains = None
    if arm.method == "creps":
        cands = search.ask()
        omegas = np.array([c.omega for c in cands])
        contexts = [None if c.context is None else [float(x) for x in c.context]
                    for c in cands]
        if terrain is not None:
            terrains = [terrain(c) for c in cands]
    else:
        if terrain is not None:
            raise ValueError("a terrain per sample needs a CREPS arm")
        omegas = search.ask()
    rewards, cons = evaluator.evaluate_batch(omegas, terrains=terrains,
                                             screen_stalls=screen_stalls,
                                             learning_reward=learning_reward)
    ran = sum(len(v.results) for v in evaluator.last_verdicts)
    if arm.method == "creps":
        for c, r, k in zip(cands, rewards, cons, strict=True):
            search.tell(c.id, float(r), k)
        rec = search.update()
        pol = search.policy
        # a contextual policy's mean at phi = 0 (the middle of the context range)
        mean = np.asarray(pol.bias if getattr(pol, "n_features", 0) else pol.mean(), float)
        cov = getattr(search.policy, "cov", None)
        std = None if cov is None else np.sqrt(np.diag(cov))
        extra = {"expected_reward": rec.result.expected_reward,
                 "expected_safety": float(rec.result.expected_constraints[0]),
                 "feasible": bool(rec.result.feasible), "kl": rec.result.kl,
                 "policy_kl": float(rec.policy_kl)}
        if getattr(pol, "n_features", 0):
            extra["policy_gain"] = np.asarray(pol.gain, float).tolist()
    else:
        search.tell(omegas, rewards, cons)
        mean, std, extra = search.mean(), search.std(), {}
    seed0 = ev["batch_seed"]   # the verdicts' start-offset seeds, one per sample
    samples = [{"omega": [float(w) for w in omega], "seed": seed0 + i, "reward": float(r),
                "constraints": [float(c) for c in k], "safe": bool(v.safe),
                "failing_variant": v.failing_variant,
                "event": None if v.first_unsafe is None else v.first_unsafe.cause,
                "ended": ending(v), "variant_rollouts": len(v.results),
                **({"context": contexts[i]} if contexts and contexts[i] is not None else {})}
               for i, (omega, r, k, v) in enumerate(zip(omegas, rewards, cons,
                                                        evaluator.last_verdicts, strict=True))]
    state["trajectories"] += ran
    state["evaluator"] = evaluator.state()
    row = {"iteration": len(state["history"]), "samples": len(omegas),
           "trajectories": state["trajectories"],
           "nominal_trajectories": (len(state["history"]) + 1) * len(omegas)
           * evaluator.n_variants,
           "mean_reward": float(np.mean(rewards)), "std_reward": float(np.std(rewards)),
           "mean_safety": float(np.mean(cons[:, 0])),
           "mean_within_limits": float(np.mean(cons[:, 1])),
           "crossed": int(sum(1 for v in evaluator.last_verdicts if v.safe
                              and v.reward > CROSSED_REWARD)),
           "screened": int(sum(1 for v in evaluator.last_verdicts if v.screened)),
           "policy_mean": mean.tolist(), "policy_std": None if std is None else std.tolist(),
           "wall_s": round(time.perf_counter() - t0, 2), **extra, "samples_detail": samples}
    state["history"].append(row)
    return row


def ending(verdict: Any) -> str:
    """How a sample's cautious verdict ended: ``unsafe:<cause>``, or for a safe one how its
    worst variant's rollout ended (``clear``, ``stall``, or ``full``: it ran the whole
    episode)."""
    if verdict.first_unsafe is not None:
        return f"unsafe:{verdict.first_unsafe.cause}"
    worst = min(verdict.results, key=lambda r: r.reward)
    return str(worst.terminated) if worst.terminated is not None else "full"


def save_state(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(state, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_state(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:
        with open(path, "rb") as fh:
            state = pickle.load(fh)
    except Exception as exc:  # a state file is ours: anything unreadable is corrupt
        raise SystemExit(f"{path}: unreadable run state ({type(exc).__name__}: {exc}); "
                         f"delete that run's directory to run it again") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise SystemExit(f"{path}: not an experiment run state")
    return state


# ----------------------------------------------------------------------------- final


#: the fresh samples' verdict seeds start here (plus 10**6 per seed): learning's stay below
FRESH_SEED_OFFSET = 500_000


def final_policy(state: dict[str, Any], arm: Arm) -> Any:
    """A run's upper-level policy after its last update (CMA-ES: its search distribution
    as a Gaussian)."""
    search = state["search"]
    if arm.method == "creps":
        return search.policy
    from creps_ros.core.gaussian import LinearGaussianPolicy

    return LinearGaussianPolicy(search.mean(), search.cov())


def evaluate_final(state: dict[str, Any], arm: Arm, exp: Experiment, evaluator: Any,
                   init: str, seed: int) -> dict[str, Any]:
    """The final policy on samples it has never been judged on: ``samples`` fresh draws,
    judged as the gate judges (new start offsets), and each once more on a model drawn
    inside the gate's uncertainty ranges, run to the full episode with the ground-truth
    limits."""
    from creps_ros.sim.cautious import VariantTask, draw_variant, run_variant

    policy = final_policy(state, arm)
    rng = np.random.default_rng([seed, zlib.crc32(init.encode()), 1])
    omegas = policy.sample(rng, exp.samples)
    evaluator.restore({"batch_seed": 10**6 * seed + FRESH_SEED_OFFSET,
                       "failures": [0] * evaluator.n_variants})
    # every variant of every fresh sample, whatever the learning batches screened
    rewards, cons = evaluator.evaluate_batch(omegas, screen_stalls=False,
                                             learning_reward="stop_at_unsafe")
    crossed = sum(1 for v in evaluator.last_verdicts if v.safe and v.reward > CROSSED_REWARD)
    cfg = evaluator.config
    tasks = []
    for w in omegas:
        variant = draw_variant(cfg, rng)
        tasks.append(VariantTask(tuple(float(x) for x in w), int(rng.integers(2**31 - 1)),
                                 variant.apply(cfg).replace(
                                     episode={"early_termination": False})))
    drawn = evaluator.executor.map(run_variant, tasks)
    return {"fresh_samples": len(omegas), "fresh_reward": float(np.mean(rewards)),
            "fresh_safety": float(np.mean(cons[:, 0])), "fresh_crossed": crossed,
            "drawn_reward": float(np.mean([r.reward for r in drawn])),
            "drawn_safety": float(np.mean([1.0 if r.safe else 0.0 for r in drawn])),
            "samples": [{"omega": [float(x) for x in w], "reward": float(r),
                         "safe": bool(k[0]), "drawn_reward": float(d.reward),
                         "drawn_safe": bool(d.safe),
                         "drawn_event": None if d.first_unsafe is None
                         else d.first_unsafe.cause}
                        for w, r, k, d in zip(omegas, rewards, cons, drawn, strict=True)]}


def run_motion(out: Path, exp: Experiment, runs: dict, rollouts: int, executor: Any
               ) -> list[dict[str, Any]]:
    """Fig. 6: the motion of each arm's final policies and of the climbing reference in the
    nominal model; writes ``motion.json`` and ``fig6_histograms.png``."""
    from creps_ros.learning.plots import plot_motion
    from creps_ros.sim.config import load_config
    from creps_ros.sim.motion import sample_motion
    from creps_ros.sim.references import CLIMB

    cfg = load_config()
    samples = [sample_motion("climbing reference", [CLIMB], rollouts, cfg, executor=executor)]
    for arm in exp.arms:
        for init in exp.initial_policies:
            finals = [runs[(arm.name, init, s)][-1]["policy_mean"] for s in range(exp.seeds)
                      if runs.get((arm.name, init, s))]
            if finals:
                samples.append(sample_motion(f"{arm.name}/{init}", finals, rollouts, cfg,
                                             executor=executor))
    rows = [{"policy": m.name, "omegas": [list(w) for w in m.omegas], "rollouts": m.rollouts,
             "safe": m.safe, "crossed": m.crossed, "mean_reward": m.mean_reward,
             **m.figures()} for m in samples]
    atomic_write_text(out / "motion.json", json.dumps(
        {"model": "nominal (config/sim.yaml), exact height, early termination",
         "hit_limit": cfg.safety.hit_limit, "rows": rows}, indent=1))
    plot_motion(out / "fig6_histograms.png", samples, cfg.safety.hit_limit,
                title=f"Motion of the final policies, {rollouts} rollouts each, nominal model")
    return rows


# ----------------------------------------------------------------------------- main


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m creps_ros experiment",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--profile", required=True, help="a profile of config/experiment.yaml")
    ap.add_argument("--out", type=Path, required=True, help="results (resumes if present)")
    ap.add_argument("--arms", default=None, help="comma-separated arms (default: profile)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per arm (default: profile)")
    ap.add_argument("--config", type=Path, default=None, help="another experiment.yaml")
    ap.add_argument("--executor", choices=EXECUTOR_KINDS, default="process")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--report", action="store_true",
                    help="only rewrite the report from the runs' saved states (no rollouts; "
                         "safe while another process continues the runs)")
    ap.add_argument("--motion", type=int, default=10,
                    help="rollouts per policy of the final motion comparison (0: skip)")
    ap.add_argument("--no-context", dest="context", action="store_false",
                    help="skip the profile's contextual part (--arms and --seeds apply to "
                         "the arms only; the part has its own seeds)")
    args = ap.parse_args(argv)
    if args.motion < 0:
        ap.error(f"--motion must be >= 0, got {args.motion}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        exp = load_experiment(args.profile, args.config,
                              args.arms.split(",") if args.arms else None, args.seeds)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    if args.report:
        return _report_only(out, exp)
    from creps_ros.safety.evaluator import CautiousEvaluator
    from creps_ros.sim.quiet import c_stdout_redirected

    evaluator = CautiousEvaluator(executor=args.executor, workers=args.workers,
                                  ray_address=args.ray_address)
    key = exp.key(evaluator.model_id)
    out.mkdir(parents=True, exist_ok=True)
    key_path = out / "experiment.json"
    if key_path.exists():
        if json.loads(key_path.read_text(encoding="utf-8")) != key:
            evaluator.close()
            print(f"error: {out} holds another experiment (profile, arms, CREPS settings "
                  f"or simulator model differ); use another --out", file=sys.stderr)
            return 2
    else:
        atomic_write_text(key_path, json.dumps(key, indent=1))
    context_key = out / "context" / "experiment.json"
    if exp.context is not None and args.context and context_key.exists() and not \
            exp.context.matches(json.loads(context_key.read_text(encoding="utf-8")),
                                evaluator.model_id):
        evaluator.close()
        print(f"error: {out / 'context'} holds another contextual design or simulator "
              f"model; use another --out or --no-context", file=sys.stderr)
        return 2

    t_start = time.perf_counter()
    runs: dict[tuple[str, str, int], list[dict]] = {}
    finals: dict[tuple[str, str, int], dict[str, Any]] = {}
    print(f"experiment {exp.profile}: arms {[a.name for a in exp.arms]}, initial policies "
          f"{list(exp.initial_policies)}, {exp.seeds} seed(s), {exp.iterations} x "
          f"{exp.samples} cautious samples per run; results in {out}", flush=True)
    with evaluator:
        plan = [(arm, init, s) for s in range(exp.seeds) for arm in exp.arms
                for init in exp.initial_policies]
        for arm, init, s in plan:
            run_dir = out / arm.name / init / f"seed{s}"
            run_dir.mkdir(parents=True, exist_ok=True)
            state = load_state(run_dir / "state.pkl") or _new_state(exp, arm, init, s)
            runs[(arm.name, init, s)] = state["history"]
            while len(state["history"]) < exp.iterations:
                with c_stdout_redirected(to_stderr=False):
                    row = run_iteration(state, arm, evaluator,
                                        screen_stalls=exp.screen_stalls,
                                        learning_reward=exp.learning_reward)
                save_state(run_dir / "state.pkl", state)
                runs[(arm.name, init, s)] = state["history"]
                print(f"  {arm.name:<11} {init:<10} seed {s} it {row['iteration']:>2}: "
                      f"mean reward {row['mean_reward']:.3f}, safety "
                      f"{row['mean_safety']:.2f}, crossed {row['crossed']}/{row['samples']}, "
                      f"{row['trajectories']} trajectories, {row['wall_s']:.0f} s",
                      flush=True)
                write_report(out, exp, runs, finals, time.perf_counter() - t_start)
            key = (arm.name, init, s)
            if "final" not in state:
                with c_stdout_redirected(to_stderr=False):
                    state["final"] = evaluate_final(state, arm, exp, evaluator, init, s)
                save_state(run_dir / "state.pkl", state)
                f = state["final"]
                print(f"  {arm.name:<11} {init:<10} seed {s} final policy: fresh reward "
                      f"{f['fresh_reward']:.3f}, safety {f['fresh_safety']:.2f}; on drawn "
                      f"models {f['drawn_reward']:.3f}, {f['drawn_safety']:.2f}", flush=True)
            policy_file = out / "policies" / f"{run_name(key)}.json"
            policy_file.parent.mkdir(exist_ok=True)
            final_policy(state, arm).save(policy_file)
            finals[key] = {**state["final"], "policy": str(policy_file.relative_to(out))}
            write_report(out, exp, runs, finals, time.perf_counter() - t_start)
        if exp.context is not None and args.context:
            from creps_ros.cli.experiment_context import run_context

            run_context(out, exp, evaluator, lambda: write_report(
                out, exp, runs, finals, time.perf_counter() - t_start))
    if args.motion:
        from creps_ros.sim.executors import make_executor

        print(f"motion of the final policies: {args.motion} rollouts each", flush=True)
        with make_executor(args.executor, args.workers, args.ray_address) as ex:
            run_motion(out, exp, runs, args.motion, ex)
    write_report(out, exp, runs, finals, time.perf_counter() - t_start)
    print((out / "summary.md").read_text(encoding="utf-8"))
    return 0


def _same_design(stored: dict[str, Any], current: dict[str, Any]) -> bool:
    """Whether a directory's key describes this experiment, the simulator model aside (a
    report reads the runs, it does not continue them). A CREPS setting the stored key
    lacks was added to the code after those runs; it matches if this experiment keeps it
    at its default, which is what those runs did."""
    defaults = json.loads(json.dumps(dataclasses.asdict(CrepsSettings()), default=str))
    now = {k: v for k, v in current.items() if k != "model"}
    then = {k: v for k, v in stored.items() if k != "model"}
    if "settings" in now and isinstance(then.get("settings"), dict):
        added = set(now["settings"]) - set(then["settings"])
        if any(now["settings"][k] != defaults.get(k) for k in added):
            return False
        now["settings"] = {k: v for k, v in now["settings"].items() if k not in added}
    return now == then


def _report_only(out: Path, exp: Experiment) -> int:
    """Rewrite the report from the states the runs saved (none is changed)."""
    key_path = out / "experiment.json"
    if not key_path.exists():
        print(f"error: {out} holds no experiment", file=sys.stderr)
        return 2
    key = json.loads(key_path.read_text(encoding="utf-8"))
    if not _same_design(key, exp.key("")):
        print(f"error: {out} holds another experiment (profile, arms or CREPS settings "
              f"differ)", file=sys.stderr)
        return 2
    runs: dict[tuple[str, str, int], list[dict]] = {}
    finals: dict[tuple[str, str, int], dict[str, Any]] = {}
    for s in range(exp.seeds):
        for arm in exp.arms:
            for init in exp.initial_policies:
                state = load_state(out / arm.name / init / f"seed{s}" / "state.pkl")
                if state is None:
                    continue
                runs[(arm.name, init, s)] = state["history"]
                if "final" in state:
                    policy = Path("policies") / f"{run_name((arm.name, init, s))}.json"
                    finals[(arm.name, init, s)] = {**state["final"], "policy": str(policy)}
    context_key = out / "context" / "experiment.json"
    if exp.context is not None and context_key.exists():
        if not exp.context.matches(json.loads(context_key.read_text(encoding="utf-8")), None):
            print(f"error: {out / 'context'} holds another contextual design",
                  file=sys.stderr)
            return 2
        from creps_ros.cli.experiment_context import write_context_report

        write_context_report(out, exp)
    write_report(out, exp, runs, finals, None)
    print((out / "summary.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
