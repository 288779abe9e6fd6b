"""Obstacle variants and the pluggable height source."""

import numpy as np
import pytest

from creps_ros.perception.terrain_map import HeightQuery, HeightStatus
from creps_ros.sim.episode import rollout

from .conftest import CLIMB, FLAT


def test_a_low_step_is_crossed_even_with_flat_flippers(config) -> None:
    res = rollout(FLAT, seed=0, config=config.replace(terrain={"kind": "step",
                                                               "step_height": 0.06}))
    assert res.safe and res.reward > 0.85


def test_climbing_policy_crosses_a_100_mm_step(config) -> None:
    res = rollout(CLIMB, seed=0, config=config.replace(terrain={"kind": "step",
                                                                "step_height": 0.10}))
    assert res.safe and res.reward > 0.85


def test_climbing_policy_crosses_the_pallet_turned_by_90_degrees(config) -> None:
    res = rollout(CLIMB, seed=0, config=config.replace(terrain={"along_length": False}))
    assert res.safe and res.reward > 0.85


def test_flat_flippers_also_stall_at_a_yawed_pallet(config) -> None:
    res = rollout(FLAT, seed=0, config=config.replace(terrain={"yaw": 0.26}))
    assert res.safe and res.reward < 0.15


class ConstantHeight:
    """A stand-in for the octomap: always reports the same height (the perception
    HeightSource protocol, built per episode from a HeightContext)."""

    def __init__(self, ctx) -> None:
        self.calls = 0

    def height_ahead(self, base_pose, *, lookahead=None, front_offset=None,
                     reference_z=None) -> HeightQuery:
        self.calls += 1
        return HeightQuery(0.144, HeightStatus.OK, 1, 1, 1, 1, False, 0.0, 0.0, 0.0)


def test_height_source_is_pluggable(config) -> None:
    cfg = config.replace(episode={"duration": 2.0})
    res = rollout(CLIMB, seed=0, config=cfg, height_source=ConstantHeight)
    assert np.all(res.traces["height_ahead"] == 0.144)
    assert res.traces["front_cmd"][0] == pytest.approx(0.5 + 3.0 * 0.144)


def test_default_height_source_sees_the_pallet_before_the_body_reaches_it(config) -> None:
    res = rollout(CLIMB, seed=0, config=config)
    h = res.traces["height_ahead"]
    assert h[0] == pytest.approx(0.0, abs=1e-3)
    assert h.max() == pytest.approx(0.144, abs=0.03)
    assert h.min() == pytest.approx(-0.144, abs=0.03)  # the far edge, seen from on top
