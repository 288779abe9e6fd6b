"""The motion comparison of Fig. 6 (creps_ros.sim.motion) on the reference policies."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.sim.motion import sample_motion

from .conftest import AGGRESSIVE, CLIMB, FLAT


def test_the_climbing_reference_crosses_and_its_motion_stays_below_the_limits(config):
    m = sample_motion("climb", [CLIMB], rollouts=2, config=config)
    assert (m.rollouts, m.safe, m.crossed) == (2, 2, 2)
    f = m.figures()
    assert f["accel_p50"] <= f["accel_p99"] <= f["accel_max"] < config.safety.hit_limit
    assert 10.0 < f["pitch_max"] < config.safety.tilt_limit_deg  # it climbs, it does not flip
    # samples after the placement transient only, one per control step
    steps = len(m.base_accel)
    assert steps == len(m.pitch_deg) and steps > 2 * 8 * config.episode.control_hz


def test_a_policy_that_flips_the_robot_shows_it_in_the_pitch_tail(config):
    climb = sample_motion("climb", [CLIMB], rollouts=1, config=config).figures()
    flip = sample_motion("aggressive", [AGGRESSIVE], rollouts=1, config=config)
    assert flip.safe == 0
    assert flip.figures()["pitch_max"] > max(45.0, climb["pitch_max"] + 20.0)


def test_rollouts_cycle_through_the_policies_with_consecutive_seeds(config):
    both = sample_motion("runs", [FLAT, CLIMB], rollouts=2, config=config, seed=5)
    assert both.crossed == 1 and both.safe == 2   # the flat one stalls, the climb crosses
    alone = sample_motion("flat", [FLAT], rollouts=1, config=config, seed=5)
    np.testing.assert_array_equal(both.base_accel[:len(alone.base_accel)], alone.base_accel)
    with pytest.raises(ValueError):
        sample_motion("none", [], rollouts=1, config=config)
