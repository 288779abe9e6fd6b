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

__all__ = ["WORLDS", "RealWorld", "load_real_world", "real_world_config"]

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
