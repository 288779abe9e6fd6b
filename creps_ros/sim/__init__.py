"""Headless PyBullet simulator of the Safe Traversal task: a tracked rover with four
position-controlled flippers driving over a EUR 1 pallet (or a variant obstacle).

No rclpy here: usable offline and from the ROS nodes alike.  Entry points:
:func:`rollout` for one episode, :class:`SafeTraversalEpisode` for step-wise control,
:func:`evaluate_cautious` for the worst case over model variants, :class:`Terrain` for the
exact terrain height.  Model choices: docs/simulator.md.

Names are imported lazily, so ``import creps_ros.sim.executors`` (or ``.laser``) does not
load PyBullet.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SimConfig": "config",
    "load_config": "config",
    "CautiousVerdict": "cautious",
    "Variant": "cautious",
    "evaluate_cautious": "cautious",
    "evaluate_cautious_batch": "cautious",
    "evaluate_cautious_staged": "cautious",
    "variant_design": "cautious",
    "UnsafeEvent": "detectors",
    "ExactHeightAhead": "height_sources",
    "HeightSource": "height_sources",
    "LaserTerrainMap": "height_sources",
    "Observation": "episode",
    "RolloutResult": "episode",
    "SafeTraversalEpisode": "episode",
    "rollout": "episode",
    "Box": "terrain",
    "Terrain": "terrain",
    "pallet_boxes": "terrain",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
