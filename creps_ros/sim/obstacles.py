"""Named obstacle presets: short names for the terrain variants of ``config/sim.yaml``.

The command line (``rollout``, ``render``, the rover demo) picks an obstacle by name, so
a reader can reproduce a result without spelling out terrain fields. Every preset is only
a set of ``terrain`` fields applied with :meth:`SimConfig.replace` on top of the loaded
model, so it never changes the robot, the physics or the safety thresholds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from creps_ros.sim.config import SimConfig, load_config


@dataclass(frozen=True)
class ObstaclePreset:
    """A named terrain variant: the ``terrain`` fields it sets and what it is."""

    name: str
    description: str
    terrain: dict[str, Any]


_PRESETS = (
    ObstaclePreset("pallet", "EUR 1 pallet, 144 mm, driven along its 1200 mm side (default)",
                   {"kind": "pallet", "along_length": True, "yaw": 0.0}),
    ObstaclePreset("pallet_across", "EUR 1 pallet turned by 90 deg (across its 800 mm side)",
                   {"kind": "pallet", "along_length": False, "yaw": 0.0}),
    ObstaclePreset("pallet_yaw15", "EUR 1 pallet approached at 15 deg",
                   {"kind": "pallet", "along_length": True, "yaw": math.radians(15.0)}),
    ObstaclePreset("double_pallet", "two stacked EUR 1 pallets, 288 mm",
                   {"kind": "double_pallet", "along_length": True, "yaw": 0.0}),
    ObstaclePreset("step_60", "60 mm step, 1.2 m long",
                   {"kind": "step", "step_height": 0.060, "yaw": 0.0}),
    ObstaclePreset("step_100", "100 mm step, 1.2 m long",
                   {"kind": "step", "step_height": 0.100, "yaw": 0.0}),
    ObstaclePreset("step_144", "144 mm step (pallet height, solid), 1.2 m long",
                   {"kind": "step", "step_height": 0.144, "yaw": 0.0}),
    ObstaclePreset("flat", "no obstacle: flat ground",
                   {"kind": "flat", "yaw": 0.0}),
)

#: Preset name -> preset, in the order the help text lists them.
OBSTACLES: dict[str, ObstaclePreset] = {p.name: p for p in _PRESETS}


def obstacle_config(name: str, base: SimConfig | None = None) -> SimConfig:
    """``base`` (default: ``config/sim.yaml``) with the terrain of preset ``name``.

    Raises ``ValueError`` naming the valid presets, so a typo is reported, not simulated
    on the default pallet."""
    preset = OBSTACLES.get(name)
    if preset is None:
        raise ValueError(f"unknown obstacle {name!r}; choose one of {', '.join(OBSTACLES)}")
    cfg = base if base is not None else load_config()
    return cfg.replace(terrain=dict(preset.terrain))


def describe_obstacles() -> str:
    """One line per preset, for ``--help``."""
    width = max(len(n) for n in OBSTACLES)
    return "\n".join(f"  {p.name:<{width}}  {p.description}" for p in OBSTACLES.values())
