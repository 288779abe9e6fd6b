"""The embedded robot's world: what ``sim_rover`` is and the cautious simulator is not.

The gate judges a policy in the model family of config/sim.yaml: the nominal model at the
corners of the ``uncertainty`` ranges, with the exact terrain height. If the embedded robot
were a draw from those same ranges, the gate would be right by construction and the real
phase would have nothing to correct. ``config/real_world.yaml`` therefore states a world
outside that family: another physics rate and solver, a pallet as built (tolerances and a
warped deck, seeded), the controller's own octomap (optional laser range noise), and a stated
parameter set. :func:`real_world_config` turns it into a :class:`SimConfig`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from creps_ros.common.resources import config_path
from creps_ros.common.yaml_config import ConfigError, read_yaml
from creps_ros.sim.cautious import Variant
from creps_ros.sim.config import SimConfig, _coerce

__all__ = ["WORLDS", "RealWorld", "load_real_world", "real_world_config", "reality_gap"]

#: sim_rover's worlds: the stated real world, a draw inside the gate's ranges, the nominal model.
WORLDS = ("real", "draw", "nominal")
#: Sections of config/real_world.yaml that change a SimConfig section.
_SECTIONS = ("physics", "terrain", "perception", "rover")


@dataclass(frozen=True)
class RealWorld:
    """Changes per SimConfig section, and the stated physical parameters."""

    sections: dict[str, dict[str, Any]]
    model: Variant
    source: str

    def describe(self) -> str:
        m = self.model
        return (f"real world ({self.source}): friction {m.terrain_friction:.2f}, mass "
                f"x{m.mass_scale:.2f}, COM ({m.com_x:+.3f}, {m.com_z:+.3f}) m, delay "
                f"{m.actuation_delay * 1e3:.0f} ms, "
                + ", ".join(f"{k} {v}" for sec in self.sections.values()
                            for k, v in sec.items()))


def load_real_world(path: str | Path | None = None) -> RealWorld:
    """Read and check a real-world file (default: the package's config/real_world.yaml);
    unknown sections or keys and values of the wrong kind are errors."""
    path = Path(path) if path else config_path("real_world.yaml")
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections")
    unknown = set(data) - {*_SECTIONS, "model"}
    if unknown:
        raise ConfigError(f"{path}: unknown sections {sorted(unknown)}; "
                          f"expected {[*_SECTIONS, 'model']}")
    defaults = SimConfig()
    sections: dict[str, dict[str, Any]] = {}
    for name in _SECTIONS:
        given = data.get(name) or {}
        checked = _coerce(type(getattr(defaults, name)), given, f"{path}: {name}")
        sections[name] = {k: getattr(checked, k) for k in given}
    model_data = data.get("model") or {}
    fields = {f.name for f in dataclasses.fields(Variant)} - {"name"}
    unknown = set(model_data) - fields
    if unknown or set(model_data) != fields:
        raise ConfigError(f"{path}: model needs exactly the keys {sorted(fields)}; "
                          f"unknown {sorted(unknown)}, missing {sorted(fields - set(model_data))}")
    try:
        model = Variant("real_world", **{k: float(v) for k, v in model_data.items()})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: model: {exc}") from None
    return RealWorld({k: v for k, v in sections.items() if v}, model, str(path))


def real_world_config(base: SimConfig, world: RealWorld, seed: int) -> SimConfig:
    """``base`` (the simulator's config with the obstacle preset) turned into the real
    world; ``seed`` draws the pallet's tolerances."""
    cfg = world.model.apply(base)
    sections = {k: dict(v) for k, v in world.sections.items()}
    sections.setdefault("terrain", {})["tolerance_seed"] = int(seed)
    return cfg.replace(**sections)


def reality_gap(base: SimConfig, world: RealWorld, seed: int, *, scan_rate: float,
                lockstep: bool, command_latency: float) -> list[dict[str, Any]]:
    """The named differences between the embedded robot (``world`` with sim_rover's
    ``seed``, ``scan_rate`` and time mode) and the gate's model (``base``: config/sim.yaml
    with the obstacle preset), each with its value on both sides, whether the gate's
    variants cover it and why (docs/demo.md, "The reality gap")."""
    cfg = real_world_config(base, world, seed)
    unc, m = base.uncertainty, world.model
    dt = 1.0 / base.episode.control_hz
    steps = round(command_latency / dt)
    latency = round(steps * dt, 6) if lockstep else None
    delay = m.actuation_delay

    def inside(value: float, rng: tuple[float, float]) -> bool:
        return rng[0] <= value <= rng[1]

    total = None if latency is None else round(latency + delay, 6)
    gap = [
        {"name": "physics rate",
         "robot": {"rate_hz": cfg.physics.rate_hz,
                   "solver_iterations": cfg.physics.solver_iterations},
         "gate": {"rate_hz": base.physics.rate_hz,
                  "solver_iterations": base.physics.solver_iterations},
         "modelled": False,
         "why": "one integrator in every variant: the difference is unmodelled dynamics, "
                "which only the real phase sees"},
        {"name": "pallet as built",
         "robot": {"tolerance_m": cfg.terrain.tolerance, "warp_m": cfg.terrain.warp,
                   "tolerance_seed": int(seed)},
         "gate": {"tolerance_m": base.terrain.tolerance, "warp_m": base.terrain.warp},
         "modelled": False,
         "why": "the variants change the robot, not the terrain's geometry (millimetres "
                "against the 2 cm voxels the controller sees)"},
        {"name": "perception",
         "robot": {"height": "the controller's octomap from the simulated laser",
                   "resolution_m": cfg.perception.resolution, "scan_rate_hz": scan_rate,
                   "laser_range_noise_m": cfg.perception.laser_range_noise},
         "gate": {"height": "the exact terrain height",
                  "height_noise_m": list(unc.height_noise),
                  "pitch_noise_rad": list(unc.pitch_noise)},
         "modelled": False,
         "why": "the noise corners add Gaussian height noise held for a scan period; the "
                "octomap's errors are not Gaussian (a +1 cm bias, occlusion and unknown "
                "cells at the start and at the far edge, larger errors at the faces)"},
        {"name": "sensor-to-actuation latency",
         "robot": {"command_latency_s": latency, "actuation_delay_s": delay,
                   "total_s": total,
                   "mode": "lock-step" if lockstep else
                   "free-running: the controller's wall-clock latency x the real-time "
                   "factor reached, plus the actuation delay"},
         "gate": {"actuation_delay_s": list(unc.actuation_delay)},
         "modelled": bool(total is not None and inside(total, unc.actuation_delay)),
         "why": "the variants delay every command by the range's ends; in lock-step the "
                "robot's total latency is a stated number inside that range, "
                "free-running it is accidental and unbounded"},
    ]
    for name, value, rng, unit in (
            ("terrain friction", m.terrain_friction, unc.terrain_friction, ""),
            ("body mass factor", m.mass_scale, unc.mass_scale, ""),
            ("centre of mass x offset", m.com_x, unc.com_x, "m"),
            ("centre of mass z offset", m.com_z, unc.com_z, "m")):
        gap.append({"name": name, "robot": {"value": value, "unit": unit},
                    "gate": {"range": list(rng)},
                    "modelled": inside(value, rng),
                    "why": "inside the gate's range (the variants sit at its ends; "
                           "the value is at none of them)"})
    return gap
