"""The cautious verdict (paper, section III): the worst case over model variants.

The simulator is only approximate, so a policy is called safe only if it is safe in every
variant of the uncertain parameters (``uncertainty`` in config/sim.yaml: terrain friction,
body mass, centre-of-mass x and z, sensor noise, actuation delay), judged with stricter
thresholds than the ground truth (``cautious.threshold_scale``).  A cautious simulator may
call a safe policy unsafe, never an unsafe one safe; ``python -m
creps_ros.bench.cautiousness`` measures how well this one does against fresh draws inside
the ranges.

Variant design (``cautious.design``):

* ``ff8`` -- 2^(6-3) fractional factorial, resolution III, at the range ends: factors
  A friction, B mass, C COM x, and D = AB (COM z), E = AC (delay), F = BC (noise: both stds
  at their maximum, or none).  Every main effect is balanced (4 runs low, 4 high), and the
  runs include the rear-high-COM-high-grip corner (A+ B+ C- D+) that flips robots
  backwards and the front-high-COM corner (A+ B+ C+ D+) with full delay and noise.
* ``nominal+ff8`` -- the nominal model plus ``ff8`` (9 variants).
* ``full`` -- all 2^6 corners (64 variants), for studies.

Each variant runs with its own episode seed derived from (seed, variant index), so start
x and noise differ between variants; the nominal variant keeps ``seed`` itself.  With
``cautious.square_on`` (default) every variant starts square on to the obstacle (no yaw
jitter): with both front flippers meeting the face together some policies rear up past
the tilt limit, which a start yawed by more than ~0.15 deg avoids -- the seeds' random yaw
hid it (measured: docs/simulator.md, "How cautious").  The verdict is deterministic per
(policy, seed, variant) and does not depend on the executor (tasks carry everything).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from creps_ros.sim.config import LEARNING_REWARDS, SimConfig, UncertaintyConfig, load_config
from creps_ros.sim.detectors import UnsafeEvent
from creps_ros.sim.episode import RolloutResult, Termination, rollout

Progress = Callable[[int, int], None]

REWARD_MODES = ("worst", "mean", "nominal")
DESIGNS = ("ff8", "nominal+ff8", "full")
#: Factor order of the designs (names as in config/sim.yaml ``uncertainty``).
FACTORS = ("terrain_friction", "mass_scale", "com_x", "com_z", "actuation_delay", "noise")
_SHORT = ("F", "M", "X", "Z", "D", "N")


@dataclass(frozen=True)
class Variant:
    """One model variant: absolute terrain friction, body-mass factor, COM offsets added to
    the nominal ones [m], sensor-noise stds [rad], [m] and actuation delay [s]."""

    name: str
    terrain_friction: float
    mass_scale: float = 1.0
    com_x: float = 0.0
    com_z: float = 0.0
    pitch_noise: float = 0.0
    height_noise: float = 0.0
    actuation_delay: float = 0.0

    def apply(self, cfg: SimConfig) -> SimConfig:
        """The model of this variant (physics, sensing and actuation changed; thresholds not)."""
        rc = cfg.rover
        com = (rc.com_offset[0] + self.com_x, rc.com_offset[1], rc.com_offset[2] + self.com_z)
        return cfg.replace(
            terrain={"friction": self.terrain_friction},
            rover={"body_mass": rc.body_mass * self.mass_scale, "com_offset": com},
            episode={"pitch_noise": self.pitch_noise, "height_noise": self.height_noise,
                     "actuation_delay": self.actuation_delay},
        )


def nominal_variant(cfg: SimConfig) -> Variant:
    return Variant("nominal", terrain_friction=cfg.terrain.friction)


def _corner(levels: Sequence[int], unc: UncertaintyConfig) -> Variant:
    """Variant at the range ends given by ``levels`` (-1 low, +1 high) in FACTORS order."""
    def pick(rng: tuple[float, float], level: int) -> float:
        return float(rng[0] if level < 0 else rng[1])

    fr, ms, cx, cz, dl, nz = levels
    name = "".join(f"{s}{'+' if lv > 0 else '-'}" for s, lv in zip(_SHORT, levels, strict=True))
    return Variant(
        name=name,
        terrain_friction=pick(unc.terrain_friction, fr),
        mass_scale=pick(unc.mass_scale, ms),
        com_x=pick(unc.com_x, cx),
        com_z=pick(unc.com_z, cz),
        actuation_delay=pick(unc.actuation_delay, dl),
        pitch_noise=pick(unc.pitch_noise, nz),
        height_noise=pick(unc.height_noise, nz),
    )


def variant_design(cfg: SimConfig, design: str | None = None) -> tuple[Variant, ...]:
    """The variants of ``design`` (default ``cfg.cautious.design``) over ``cfg.uncertainty``."""
    design = cfg.cautious.design if design is None else design
    unc = cfg.uncertainty
    if design in ("ff8", "nominal+ff8"):
        runs = []
        for a, b, c in itertools.product((-1, 1), repeat=3):
            runs.append(_corner((a, b, c, a * b, a * c, b * c), unc))
        if design == "nominal+ff8":
            runs.insert(0, nominal_variant(cfg))
        return tuple(runs)
    if design == "full":
        return tuple(_corner(lv, unc) for lv in itertools.product((-1, 1), repeat=6))
    raise ValueError(f"unknown variant design {design!r}; choose one of {DESIGNS}")


def draw_variant(cfg: SimConfig, rng: np.random.Generator, name: str = "draw") -> Variant:
    """A variant drawn uniformly inside the ``uncertainty`` ranges (noise stds and delay
    too): what the real robot might be, for checking the verdict's cautiousness."""
    unc = cfg.uncertainty

    def u(r: tuple[float, float]) -> float:
        return float(rng.uniform(r[0], r[1]))

    return Variant(name, terrain_friction=u(unc.terrain_friction), mass_scale=u(unc.mass_scale),
                   com_x=u(unc.com_x), com_z=u(unc.com_z), pitch_noise=u(unc.pitch_noise),
                   height_noise=u(unc.height_noise), actuation_delay=u(unc.actuation_delay))


def variant_seed(seed: int, index: int) -> int:
    """Episode seed of variant ``index`` for the verdict seed ``seed`` (a hash, so nearby
    seeds do not share start poses or noise)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def cautious_config(cfg: SimConfig, threshold_scale: float, stop_on_unsafe: bool,
                    square_on: bool = False, topple_tilt_deg: float | None = None
                    ) -> SimConfig:
    """Stricter thresholds (tilt and hard-hit limits times ``threshold_scale``), with
    ``square_on`` no start-yaw jitter (the start x jitter stays), and with
    ``topple_tilt_deg`` that topple stop (None: the model's)."""
    sf = cfg.safety
    episode: dict[str, object] = {"stop_on_unsafe": bool(stop_on_unsafe)}
    if topple_tilt_deg is not None:
        episode["topple_tilt_deg"] = float(topple_tilt_deg)
    if square_on:
        episode["start_yaw_jitter"] = 0.0
    return cfg.replace(
        safety={"tilt_limit_deg": sf.tilt_limit_deg * threshold_scale,
                "hit_limit": sf.hit_limit * threshold_scale},
        episode=episode,
    )


@dataclass(frozen=True)
class VariantTask:
    """One rollout of the verdict; picklable (plain config dataclasses, a name for the
    height source), so any executor runs it and gets the same result."""

    omega: tuple[float, ...]
    seed: int
    config: SimConfig
    height_source: str | None = None


def run_variant(task: VariantTask) -> RolloutResult:
    """Executor task: one rollout of one variant."""
    return rollout(np.asarray(task.omega, dtype=float), seed=task.seed, config=task.config,
                   height_source=task.height_source)


@dataclass(frozen=True, eq=False)
class CautiousVerdict:
    """Outcome of a policy over all variants.

    ``safe`` only if every variant is safe under the cautious thresholds; ``reward`` by
    ``reward_mode`` (worst / mean / nominal over variants); ``constraints`` the element-wise
    worst of the variants' constraint vectors; ``failing_variant`` and ``first_unsafe`` the
    variant whose unsafe event came first (None when safe); ``margins`` the peaks over all
    variants relative to the limits the verdict applied (> 1 means that cause fired):
    ``tilt`` and ``hit``.  With ``stop_on_unsafe`` an unsafe variant ends at its event, so
    its reward and peaks are truncated (safe variants are unaffected)."""

    safe: bool
    reward: float
    reward_mode: str
    constraints: np.ndarray
    failing_variant: str | None
    first_unsafe: UnsafeEvent | None
    margins: dict[str, float]
    threshold_scale: float
    variants: tuple[Variant, ...]
    results: tuple[RolloutResult, ...]
    #: Wall time of the verdict [s] (a batch: its wall time divided by its policies).
    wall_time: float
    #: Sum of the variants' rollout wall times [s] (the CPU the verdict cost).
    rollout_time: float
    #: A learning batch with ``screen_stalls`` stopped the policy at a variant that ended
    #: in the stall stop: not safe (not certified), the other variants not run.
    screened: bool = False

    def summary(self) -> str:
        if self.screened:
            name = next(v.name for v, r in zip(self.variants, self.results, strict=True)
                        if r.terminated == Termination.STALL)
            return (f"screened: stalled in variant {name}, reward {self.reward:.3f} "
                    f"({len(self.variants)} variant(s) run)")
        if self.safe:
            return (f"safe, reward {self.reward:.3f} ({self.reward_mode} of "
                    f"{len(self.variants)}), tilt {self.margins['tilt']:.2f}, "
                    f"hit {self.margins['hit']:.2f} of the limits")
        ev = self.first_unsafe
        assert ev is not None
        return (f"unsafe in variant {self.failing_variant}: {ev.cause} at {ev.time:.2f} s "
                f"(value {ev.value:.1f})")

    def same_outcome(self, other: CautiousVerdict) -> bool:
        """Bit-identical verdict and per-variant outcomes (everything but wall times)."""
        return (
            self.safe == other.safe
            and self.reward == other.reward
            and np.array_equal(self.constraints, other.constraints)
            and self.failing_variant == other.failing_variant
            and self.first_unsafe == other.first_unsafe
            and self.margins == other.margins
            and self.screened == other.screened
            and self.variants == other.variants
            and len(self.results) == len(other.results)
            and all(a.same_outcome(b) for a, b in zip(self.results, other.results,
                                                      strict=True))
        )


def _verdict(variants: tuple[Variant, ...], results: Sequence[RolloutResult], cfg: SimConfig,
             reward_mode: str, scale: float, wall: float,
             screened: bool = False) -> CautiousVerdict:
    safe = not screened and all(r.safe for r in results)
    rewards = np.array([r.reward for r in results])
    if reward_mode == "worst":
        reward = float(rewards.min())
    elif reward_mode == "mean":
        reward = float(rewards.mean())
    else:
        reward = float(rewards[[v.name for v in variants].index("nominal")])
    constraints = np.min(np.stack([r.constraints for r in results]), axis=0)
    if screened:
        constraints[0] = 0.0
    failing, first = None, None
    unsafe = [(r.first_unsafe.time, i) for i, r in enumerate(results)
              if r.first_unsafe is not None]
    if unsafe:
        _t, i = min(unsafe)
        failing, first = variants[i].name, results[i].first_unsafe
    sf = cfg.safety
    tilt = max(r.peaks.get("tilt_deg", 0.0) for r in results)
    hit = max(r.peaks.get("hit", 0.0) for r in results)
    margins = {"tilt": tilt / (sf.tilt_limit_deg * scale), "hit": hit / (sf.hit_limit * scale)}
    return CautiousVerdict(
        safe=safe, reward=reward, reward_mode=reward_mode, constraints=constraints,
        failing_variant=failing, first_unsafe=first, margins=margins, threshold_scale=scale,
        variants=variants, results=tuple(results), wall_time=wall,
        rollout_time=float(sum(r.wall_time for r in results)), screened=screened,
    )


@dataclass(frozen=True)
class VerdictPlan:
    """The rollouts of one verdict (run them with any executor) and how to combine them;
    lets a caller mix verdict tasks with other rollouts in one executor batch."""

    variants: tuple[Variant, ...]
    tasks: tuple[VariantTask, ...]
    config: SimConfig
    reward_mode: str
    threshold_scale: float

    def verdict(self, results: Sequence[RolloutResult], wall_time: float = 0.0
                ) -> CautiousVerdict:
        if len(results) != len(self.tasks):
            raise ValueError(f"need {len(self.tasks)} results, got {len(results)}")
        return _verdict(self.variants, results, self.config, self.reward_mode,
                        self.threshold_scale, wall_time)


def plan_verdict(
    omega: object,
    seed: int = 0,
    config: SimConfig | None = None,
    *,
    design: str | None = None,
    variants: Sequence[Variant] | None = None,
    reward: str | None = None,
    threshold_scale: float | None = None,
    stop_on_unsafe: bool | None = None,
    height_source: str | None = None,
    topple_tilt_deg: float | None = None,
) -> VerdictPlan:
    """The variant rollouts of the verdict of ``omega`` (options as :func:`evaluate_cautious`;
    ``topple_tilt_deg``: the episodes' topple stop, None: the model's)."""
    cfg = config if config is not None else load_config()
    cc = cfg.cautious
    scale = cc.threshold_scale if threshold_scale is None else float(threshold_scale)
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ValueError(f"threshold_scale must be in (0, 1], got {scale}")
    stop = cc.stop_on_unsafe if stop_on_unsafe is None else bool(stop_on_unsafe)
    mode = cc.reward if reward is None else reward
    if mode not in REWARD_MODES:
        raise ValueError(f"unknown reward mode {mode!r}; choose one of {REWARD_MODES}")
    vs = tuple(variants) if variants is not None else variant_design(cfg, design)
    if not vs:
        raise ValueError("a cautious verdict needs at least one variant")
    if len({v.name for v in vs}) != len(vs):
        raise ValueError("variant names must be unique")
    if mode == "nominal" and "nominal" not in [v.name for v in vs]:
        vs = (nominal_variant(cfg), *vs)  # the nominal reward needs the nominal model
    strict = cautious_config(cfg, scale, stop, cc.square_on, topple_tilt_deg)
    w = tuple(float(x) for x in np.asarray(omega, dtype=float).reshape(-1))
    tasks = tuple(
        VariantTask(w, int(seed) if v.name == "nominal" else variant_seed(seed, k),
                    v.apply(strict), height_source)
        for k, v in enumerate(vs)
    )
    return VerdictPlan(vs, tasks, cfg, mode, scale)


def evaluate_cautious_batch(
    omegas: Sequence[object],
    executor: object | None = None,
    seeds: Sequence[int] | None = None,
    config: SimConfig | None = None,
    *,
    progress: Progress | None = None,
    **options: object,
) -> list[CautiousVerdict]:
    """Cautious verdicts of many policies; all their variants go to ``executor`` as one
    batch (better load balance than one verdict at a time).  ``seeds`` default to
    0, 1, ...; ``progress(done, total)`` counts variant rollouts; ``options`` as for
    :func:`evaluate_cautious`."""
    from creps_ros.sim.executors import SerialExecutor

    seeds = list(range(len(omegas))) if seeds is None else list(seeds)
    if len(seeds) != len(omegas):
        raise ValueError("need one seed per policy")
    plans = [plan_verdict(w, s, config, **options) for w, s in zip(omegas, seeds, strict=True)]
    tasks = [t for p in plans for t in p.tasks]
    ex = executor if executor is not None else SerialExecutor()
    w0 = time.perf_counter()
    results = ex.map(run_variant, tasks, progress=progress)
    wall = (time.perf_counter() - w0) / max(1, len(plans))
    out, k = [], 0
    for p in plans:
        out.append(p.verdict(results[k:k + len(p.tasks)], wall))
        k += len(p.tasks)
    return out


def evaluate_cautious_staged(
    omegas: Sequence[object],
    executor: object | None = None,
    seeds: Sequence[int] | None = None,
    config: SimConfig | None = None,
    *,
    order: Sequence[int] | None = None,
    progress: Progress | None = None,
    configs: Sequence[SimConfig] | None = None,
    screen_stalls: bool = False,
    learning_reward: str | None = None,
    **options: object,
) -> list[CautiousVerdict]:
    """Cautious verdicts for learning: the variants run in waves, ``order`` giving the
    variant (an index into the design) of each wave.

    ``learning_reward`` (None: the model's ``cautious.learning_reward``):
    ``stop_at_unsafe``, every rollout stops at its first unsafe event and a policy found
    unsafe is not run in the later waves (its reward: the worst of the variants it ran,
    truncated at the event); ``paper``, every rollout runs its whole episode (ending early
    only where the robot topples past ``cautious.topple_tilt_deg``, or in the clear and
    stall stops) and an unsafe policy runs every variant: its reward is that of its runs
    to the end, as in the paper, and its safety 0.

    ``screen_stalls``: a policy whose rollout in a wave ends in the stall stop is not run
    in the later waves either; its verdict is ``screened`` and not safe (it may only ever
    reject: a screened policy might have been safe in every variant), its reward the
    worst of the variants it ran.

    ``configs``: one model per policy instead of ``config`` for all (e.g. the obstacle of
    each sample's context); they must share the variant design.

    ``safe`` is the same as :func:`evaluate_cautious_batch` gives (unsafe in one variant
    is unsafe); a safe policy's verdict is identical to it, an unsafe one's reward and
    constraints are those of the variants it ran (the worst of fewer, truncated at the
    event).  Each wave goes to ``executor`` as one batch; which policies a wave holds
    depends only on the results before it, so the verdicts do not depend on the executor
    or its workers.  ``order`` defaults to the design order; ``progress(done, total)``
    counts rollouts against the full number, and jumps when policies drop out."""
    from creps_ros.sim.executors import SerialExecutor

    seeds = list(range(len(omegas))) if seeds is None else list(seeds)
    if len(seeds) != len(omegas):
        raise ValueError("need one seed per policy")
    if configs is not None and len(configs) != len(omegas):
        raise ValueError("need one config per policy")
    models = list(configs) if configs is not None else [config] * len(omegas)
    if learning_reward is None:
        first = models[0] if models and models[0] is not None else load_config()
        learning_reward = first.cautious.learning_reward
    if learning_reward not in LEARNING_REWARDS:
        raise ValueError(f"unknown learning_reward {learning_reward!r}; choose one of "
                         f"{LEARNING_REWARDS}")
    run_on = learning_reward == "paper"
    options = {**options, "stop_on_unsafe": not run_on}
    if run_on:
        first = models[0] if models and models[0] is not None else load_config()
        options["topple_tilt_deg"] = first.cautious.topple_tilt_deg
    plans = [plan_verdict(w, s, c, **options)
             for w, s, c in zip(omegas, seeds, models, strict=True)]
    if not plans:
        return []
    n_var = len(plans[0].tasks)
    if any(p.variants != plans[0].variants for p in plans):
        raise ValueError("the policies' configs must share the variant design")
    order = list(range(n_var)) if order is None else [int(k) for k in order]
    if sorted(order) != list(range(n_var)):
        raise ValueError(f"order must be a permutation of 0..{n_var - 1}, got {order}")
    if plans[0].reward_mode == "nominal":
        nominal = [v.name for v in plans[0].variants].index("nominal")
        order.remove(nominal)
        order.insert(0, nominal)  # the nominal reward is needed of every policy
    ex = executor if executor is not None else SerialExecutor()
    ran: list[dict[int, RolloutResult]] = [{} for _ in plans]
    screened = [False] * len(plans)
    alive = list(range(len(plans)))
    total, done = len(plans) * n_var, 0
    w0 = time.perf_counter()
    for wave, k in enumerate(order):
        results = ex.map(run_variant, [plans[i].tasks[k] for i in alive])
        for i, res in zip(alive, results, strict=True):
            ran[i][k] = res
        for i in alive:
            r = ran[i][k]
            screened[i] = screen_stalls and r.safe and r.terminated == Termination.STALL
        dropped = [i for i in alive if (not run_on and not ran[i][k].safe) or screened[i]]
        alive = [i for i in alive if i not in dropped]
        done += len(results) + len(dropped) * (n_var - 1 - wave)
        if progress is not None:
            progress(done, total)
        if not alive:
            break
    wall = (time.perf_counter() - w0) / len(plans)
    out = []
    for p, got, scr in zip(plans, ran, screened, strict=True):
        ks = sorted(got)
        out.append(_verdict(tuple(p.variants[k] for k in ks), [got[k] for k in ks], p.config,
                            p.reward_mode, p.threshold_scale, wall, screened=scr))
    return out


def evaluate_cautious(
    omega: object,
    executor: object | None = None,
    seed: int = 0,
    config: SimConfig | None = None,
    *,
    design: str | None = None,
    variants: Sequence[Variant] | None = None,
    reward: str | None = None,
    threshold_scale: float | None = None,
    stop_on_unsafe: bool | None = None,
    height_source: str | None = None,
    progress: Progress | None = None,
) -> CautiousVerdict:
    """Cautious verdict of one policy ``omega`` over the variants.

    ``executor``: any :mod:`creps_ros.sim.executors` executor (default serial in this
    process); the result is the same whichever runs it.  ``design`` / ``variants``: the
    variant design by name, or explicit variants.  ``reward``: worst | mean | nominal.
    ``threshold_scale``: factor on the tilt and hard-hit limits.  ``stop_on_unsafe``: end
    each variant at its first unsafe event (for a gate).  Defaults: ``config.cautious``."""
    return evaluate_cautious_batch(
        [omega], executor, [seed], config, design=design, variants=variants, reward=reward,
        threshold_scale=threshold_scale, stop_on_unsafe=stop_on_unsafe,
        height_source=height_source, progress=progress)[0]
