"""Regression suite: reference policies with known outcomes in the default model.

Derived by experiment (docs/simulator.md, "Reference policies"); each one held with
margin over seeds 0-2.  A model change that breaks one of these is a model change, not a
flaky test: re-derive the references and say why in the docs."""

import pytest

from creps_ros.sim.episode import rollout

from .conftest import AGGRESSIVE, CLIMB, FLAT


@pytest.mark.parametrize("seed", [0, 1])
def test_flat_flippers_stall_at_the_pallet_face(config, seed: int) -> None:
    res = rollout(FLAT, seed=seed, config=config)
    assert res.safe and res.first_unsafe is None
    assert res.reward < 0.15
    assert res.peaks["tilt_deg"] < 5.0
    assert res.terminated == "stall"
    assert list(res.constraints) == [1.0, 1.0]


@pytest.mark.parametrize("seed", [0, 1])
def test_climbing_policy_crosses_safely(config, seed: int) -> None:
    res = rollout(CLIMB, seed=seed, config=config)
    assert res.safe
    assert res.reward > 0.85
    # Margins to the unsafe thresholds, so the verdict is not a coin toss.
    assert res.peaks["hit"] < config.safety.hit_limit - 10.0
    assert res.peaks["tilt_deg"] < config.safety.tilt_limit_deg - 10.0
    assert res.terminated == "clear"


@pytest.mark.parametrize("seed", [0, 1])
def test_aggressive_policy_tips_over(config, seed: int) -> None:
    res = rollout(AGGRESSIVE, seed=seed, config=config)
    assert not res.safe
    assert res.constraints[0] == 0.0
    assert res.first_unsafe.cause == "tip_over"
    assert res.peaks["tilt_deg"] > 80.0
    assert res.reward < 0.3
