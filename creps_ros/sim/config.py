"""Simulator parameters as frozen dataclasses, loadable from ``config/sim.yaml``.

The dataclass defaults *are* the reference model: the regression suite of reference
policies (test/sim) was derived with them, so changing a default is a model change
(re-derive the reference outcomes). ``config/sim.yaml`` repeats them with the reasons.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from creps_ros.common.resources import config_path
from creps_ros.common.yaml_config import ConfigError, check_value, read_yaml


@dataclass(frozen=True)
class PhysicsConfig:
    """Integrator settings; each one changes outcomes (see docs/simulator.md)."""

    rate_hz: float = 240.0
    solver_iterations: int = 20
    #: The solver stops iterating once the constraint residual is below this.
    solver_residual_threshold: float = 1e-4
    #: Bullet's implicit friction cone (True) or its pyramid approximation (False).
    cone_friction: bool = True
    contact_breaking_threshold: float = 0.004
    gravity: float = 9.81


@dataclass(frozen=True)
class RoverConfig:
    """Absolem-class geometry and dynamics (the rover of the paper's experiments).

    Frame: ``base_link`` at the body centre on the wheel-axis height, x forward, y left,
    z up; the ground lies ``wheel_radius`` below it.
    """

    body_size: tuple[float, float, float] = (0.50, 0.24, 0.14)
    body_z: float = 0.02
    body_mass: float = 20.0
    #: Centre-of-mass offset of the base from the body centre [m] (a variant knob).
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    track_y: float = 0.20
    track_width: float = 0.10
    axis_x: float = 0.25
    wheel_radius: float = 0.09
    track_mass: float = 1.0
    wheel_mass: float = 0.5
    tip_wheel_mass: float = 0.2
    flipper_y: float = 0.28
    flipper_length: float = 0.35
    flipper_tip_radius: float = 0.05
    flipper_width: float = 0.05
    flipper_mass: float = 1.0
    belt_mass: float = 0.1
    #: Belt slab thickness and how far it stands proud of the frictionless caps [m].
    belt_thickness: float = 0.02
    belt_protrusion: float = 0.002
    belt_friction: float = 0.8
    cap_friction: float = 0.0
    tip_friction: float = 0.3
    body_friction: float = 0.5
    #: Drive force limit per belt segment [N] (main track / flipper).
    track_max_force: float = 200.0
    flipper_belt_max_force: float = 200.0
    wheel_max_force: float = 200.0
    flipper_speed: float = 0.8
    flipper_torque: float = 60.0
    flipper_position_gain: float = 0.3
    flipper_limits: tuple[float, float] = (-1.0471975511965976, 1.5707963267948966)
    scanner_size: tuple[float, float, float] = (0.07, 0.07, 0.08)
    scanner_x: float = 0.10
    scanner_mass: float = 0.4
    scanner_friction: float = 0.5


@dataclass(frozen=True)
class TerrainConfig:
    """Obstacle in front of the robot; ``kind`` is one of pallet, double_pallet, step."""

    kind: str = "pallet"
    #: Distance from the front flipper tips (flat) to the obstacle face at the start [m].
    start_gap: float = 0.45
    #: Yaw of the obstacle about its face centre [rad] (angled approach).
    yaw: float = 0.0
    #: Height of a ``step`` obstacle [m]; its length along the travel direction.
    step_height: float = 0.144
    step_length: float = 1.2
    step_width: float = 2.0
    #: Travel along the pallet's 1200 mm length (True) or across its 800 mm width.
    along_length: bool = True
    friction: float = 1.0
    #: A pallet as built, not as drawn: every part's thickness, width and position off by
    #: up to this much (uniform +-, drawn from ``tolerance_seed``) [m]; 0 = exact.
    tolerance: float = 0.0
    #: Warped deck: the top boards sag towards the middle of the pallet's width by up to
    #: this much, each board also tilted along its length by the same order [m].
    warp: float = 0.0
    tolerance_seed: int = 0


@dataclass(frozen=True)
class EpisodeConfig:
    """The Safe Traversal task (paper section IV-A)."""

    speed: float = 0.3
    duration: float = 30.0
    ramp_time: float = 1.0
    control_hz: float = 40.0
    #: Look-ahead distance in front of the body front [m].
    lookahead: float = 0.20
    #: Start-pose jitter (uniform +-), drawn from the episode seed [m], [rad].
    start_x_jitter: float = 0.02
    start_yaw_jitter: float = 0.0175
    early_termination: bool = True
    #: End the episode at the first unsafe event (for a gate: the verdict is known).
    stop_on_unsafe: bool = False
    #: End the episode once the body tilt exceeds this [deg]: the robot has toppled past
    #: recovery (the paper's "topples over"; termination ``toppled``, the reward the
    #: distance so far). 0: never (the episode runs on whatever the tilt).
    topple_tilt_deg: float = 0.0
    #: Stall: robot (nearly) motionless and steady for this long [s].
    stall_time: float = 8.0
    stall_distance: float = 0.02
    #: A stalled robot may grind: tolerated jitter of tilt/pitch [rad] and of the flipper
    #: angles and commands [rad] over the stall window.
    stall_tilt: float = 0.05
    stall_flipper: float = 0.1
    #: Standing still: a robot whose pose, flipper angles and commands have not changed by
    #: more than ``still_distance`` [m] / ``still_angle`` [rad] for ``still_time`` [s] is a
    #: stall too (a fixed point: the physics gives it no way out); 0 turns this test off.
    still_time: float = 2.0
    still_distance: float = 0.002
    still_angle: float = 0.002
    #: Settled: steadiness window after clearing the obstacle [s].
    settle_time: float = 0.5
    #: Clear: rear flipper tips this far past the obstacle's far end [m].
    clear_margin: float = 0.10
    #: Steadiness tolerances over the window: tilt [rad], flipper angles [rad],
    #: forward speed deviation from commanded [m/s].
    steady_tilt: float = 0.005
    steady_flipper: float = 0.005
    steady_speed: float = 0.02
    #: Sensor noise: std of Gaussian noise on the pitch [rad] (new every control step) and
    #: the height ahead [m] (held for one scan period of ``perception.scan_rate_hz``: the
    #: map changes at that rate) that the *policy* sees; traces and detectors use the true
    #: values.  Drawn from the episode seed's Generator after the start-pose jitter.
    pitch_noise: float = 0.0
    height_noise: float = 0.0
    #: Flipper command latency [s], rounded to whole control steps (a command queue).
    actuation_delay: float = 0.0


@dataclass(frozen=True)
class SafetyConfig:
    """Unsafe-event thresholds (reasons in config/sim.yaml and docs/simulator.md)."""

    tilt_limit_deg: float = 45.0
    hit_window: float = 0.025
    hit_limit: float = 40.0
    #: Detectors ignore the first ``settle`` seconds (placement transient).
    settle: float = 0.2


@dataclass(frozen=True)
class PerceptionConfig:
    """Where the policy's "height ahead" comes from (docs/simulator.md, "Perception").

    ``source``: ``exact`` (analytic terrain through the same probe as the robot's map:
    fast, the learning default) or ``octomap`` (simulated laser -> self-filter ->
    :class:`~creps_ros.perception.terrain_map.TerrainMap`, the code the robot runs).
    ``footprint_radius``: probe footprint of the exact source [m] (0 reads the single
    point ahead, as the reference model does); ``map_footprint_radius``: that of the
    octomap source (0.04, the robot's ``ProbeConfig``: a single 2 cm voxel column is often
    unknown, and every unknown step puts the flippers in the safe pose).
    """

    source: str = "exact"
    footprint_radius: float = 0.0
    map_footprint_radius: float = 0.04
    #: Optical centre of the laser in base_link [m]: 5 mm in front of the scanner housing,
    #: 1 cm below its top (rays must not start inside the housing).
    laser_mount: tuple[float, float, float] = (0.14, 0.0, 0.16)
    #: Laser scans integrated into the octomap per second.
    scan_rate_hz: float = 10.0
    resolution: float = 0.02
    #: The fan: rays over azimuth +-60 deg and the elevation range (steeper rays would
    #: only hit the robot's own body).
    laser_azimuth: int = 64
    laser_elevation: int = 24
    laser_elevation_deg: tuple[float, float] = (-45.0, -3.0)
    laser_range_noise: float = 0.0
    #: Self-filter boxes (body, each flipper) are grown by this much on every side [m].
    self_filter_margin: float = 0.02


@dataclass(frozen=True)
class UncertaintyConfig:
    """Ranges (low, high) of the parameters the real robot may have (config/sim.yaml says
    why each range).  The cautious verdict runs variants at the ends of these ranges; the
    cautiousness benchmark draws fresh values inside them."""

    #: Friction of every terrain surface; Bullet multiplies it with the robot's link
    #: friction, so it scales belt, tip-wheel and body friction alike.
    terrain_friction: tuple[float, float] = (0.85, 1.15)
    #: Factor on the body (payload) mass.
    mass_scale: tuple[float, float] = (0.9, 1.25)
    #: Centre-of-mass offset of the body from its nominal place, x (forward) and z [m].
    com_x: tuple[float, float] = (-0.03, 0.03)
    com_z: tuple[float, float] = (-0.02, 0.04)
    #: Std of the pitch / height-ahead noise the policy sees [rad], [m].
    pitch_noise: tuple[float, float] = (0.0, 0.0087)
    height_noise: tuple[float, float] = (0.0, 0.01)
    #: Flipper command latency [s].
    actuation_delay: tuple[float, float] = (0.0, 0.1)


@dataclass(frozen=True)
class CautiousConfig:
    """The cautious verdict over variants (creps_ros/sim/cautious.py)."""

    #: ``ff8`` (2^(6-3) fractional factorial at the range ends), ``nominal+ff8`` (plus the
    #: nominal model) or ``full`` (all 64 corners).
    design: str = "ff8"
    #: The verdict's tilt and hard-hit limits are the ground-truth ones times this factor.
    threshold_scale: float = 0.85
    #: Reward of the verdict: ``worst`` | ``mean`` | ``nominal`` (over the variants).
    reward: str = "worst"
    #: End each variant at its first unsafe event (a gate needs only the verdict).
    stop_on_unsafe: bool = False
    #: Variants start square on to the obstacle (no start-yaw jitter; x jitter kept):
    #: the measured worst case of the start pose (docs/simulator.md, "How cautious").
    square_on: bool = True
    #: The gate's verdict (not the learner's batches) also runs every variant on the
    #: robot's perception path, the octomap height from the simulated laser, and is safe
    #: only if safe on both: the perception path is where false safes were found.
    gate_perception: bool = False
    #: The learner's batches (not the gate's verdict) stop a sample at its first variant
    #: that ends in the stall stop and count it as not safe: a screen that may only ever
    #: reject, which spares the other variants of the samples that stall.
    screen_stalls: bool = False
    #: How a sample of the learner's batches earns its reward (the gate's verdicts always
    #: stop at the first unsafe event): ``stop_at_unsafe``, every variant ends at its first
    #: unsafe event and a sample found unsafe runs no further variants, so an unsafe sample
    #: earns only the distance before its event; ``paper``, every variant runs its whole
    #: episode as in the paper (the reward is the distance travelled in 30 s, safety a
    #: separate 0/1), ending early only where the robot topples past recovery
    #: (``topple_tilt_deg``) or in the clear and stall stops.
    learning_reward: str = "stop_at_unsafe"
    #: ``paper`` learning reward: the tilt past which a robot has toppled [deg].
    topple_tilt_deg: float = 90.0


#: the values of ``cautious.learning_reward``
LEARNING_REWARDS = ("stop_at_unsafe", "paper")


@dataclass(frozen=True)
class SimConfig:
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    rover: RoverConfig = field(default_factory=RoverConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    cautious: CautiousConfig = field(default_factory=CautiousConfig)

    def replace(self, **sections: dict[str, Any]) -> SimConfig:
        """Copy with some fields of some sections replaced, e.g.
        ``cfg.replace(terrain={"kind": "step", "step_height": 0.1})``."""
        new = {}
        for name, changes in sections.items():
            new[name] = dataclasses.replace(getattr(self, name), **changes)
        return dataclasses.replace(self, **new)


def _coerce(cls: type, data: dict[str, Any], where: str = "") -> Any:
    """A ``cls`` from YAML data: unknown keys and values of the wrong kind are errors
    (:func:`creps_ros.common.yaml_config.check_value`: no ``bool("false")``, no
    ``int(20.7)``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__} must be a mapping, got {data!r}")
    known = {f.name: f for f in fields(cls)}
    unknown = set(data) - set(known)
    if unknown:
        raise ConfigError(f"unknown {where or cls.__name__} keys: {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        default = getattr(cls(), name)
        key = f"{where}.{name}" if where else name
        if is_dataclass(default):
            kwargs[name] = _coerce(type(default), value or {}, key)
        elif isinstance(default, tuple):
            kwargs[name] = check_value(key, value, tuple)
        elif isinstance(default, bool):
            kwargs[name] = check_value(key, value, bool)
        elif isinstance(default, int):
            kwargs[name] = check_value(key, value, int)
        elif isinstance(default, float):
            kwargs[name] = check_value(key, value, float)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def default_config_path() -> Path | None:
    """``config/sim.yaml`` of the source tree or the installed share directory, or None."""
    try:
        return config_path("sim.yaml")
    except FileNotFoundError:
        return None


def load_config(path: str | Path | None = None) -> SimConfig:
    """Read a YAML file (sections physics/rover/terrain/episode/safety/perception/
    uncertainty/cautious); missing keys keep
    the defaults, unknown keys are an error (a typo must not silently change the model)."""
    if path is None:
        path = default_config_path()
        if path is None:
            return SimConfig()
    try:
        return _coerce(SimConfig, read_yaml(path) or {})
    except ConfigError as exc:
        if str(path) in str(exc):
            raise
        raise ConfigError(f"{path}: {exc}") from None
