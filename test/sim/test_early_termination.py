"""Early termination must not change the outcome: same safety verdict and first event, and
the same reward within 0.01 (= 9 cm of the 9 m nominal distance), over policies that stall,
grind, slide along the face, climb, descend with a lowered rear and tip over.

``python -m creps_ros.bench.early_termination`` checks the same over random policies and
variants (docs/simulator.md, "Early termination")."""

import numpy as np
import pytest

from creps_ros.sim.episode import rollout

from .conftest import AGGRESSIVE, CLIMB, FLAT

POLICIES = [
    FLAT,
    CLIMB,
    AGGRESSIVE,
    np.array([0.0, 0.0, -0.2, 0.0, 0.0, 0.0]),  # tips lowered: grinds at the face
    np.array([-1.0, 3.0, 0.5, 0.0, -3.0, 0.2]),  # rear lowered on the descent
    np.array([0.73, 9.78, -0.46, -2.04, 2.25, -0.89]),  # standing on the flipper tips
    # Pinned in x at the face but sliding sideways along it (yawed ~2 deg) until a tip
    # finds a gap and the robot lurches forward 10 cm at ~11 s: a stall judged on x
    # alone stopped it at 10 s with the reward 0.019 short.
    np.array([0.075, 0.577, -0.094, 0.683, -0.067, 0.334]),
]
SEEDS = [0, 0, 0, 0, 0, 0, 8]


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(POLICIES)))
def test_early_terminated_episode_matches_the_full_one(config, k: int) -> None:
    omega, seed = POLICIES[k], SEEDS[k]
    early = rollout(omega, seed=seed, config=config)
    full = rollout(omega, seed=seed, config=config, early_termination=False)
    assert full.terminated is None and full.sim_time == pytest.approx(30.0)
    assert early.safe == full.safe
    assert early.first_unsafe == full.first_unsafe
    assert early.reward == pytest.approx(full.reward, abs=0.01)
    assert np.array_equal(early.constraints[:1], full.constraints[:1])
    assert early.constraints[1] == pytest.approx(full.constraints[1], abs=0.02)
    # The traces of the early run are a prefix of the full run's (same physics).
    n = len(early.traces["time"])
    assert np.array_equal(early.traces["x"], full.traces["x"][:n])


def test_a_robot_standing_still_is_a_stall_before_the_stall_window(config) -> None:
    still = rollout(FLAT, seed=0, config=config)
    window_only = rollout(FLAT, seed=0, config=config.replace(episode={"still_time": 0.0}))
    full = rollout(FLAT, seed=0, config=config, early_termination=False)
    assert still.terminated == window_only.terminated == "stall"
    # flat flippers stand still at the face: stopped 2 s after, not after the 8 s window
    assert still.sim_time <= config.episode.ramp_time + config.episode.stall_time - 2.0
    assert window_only.sim_time >= config.episode.ramp_time + config.episode.stall_time
    assert abs(still.reward - full.reward) <= 0.002 and still.safe == full.safe
    # the early traces are a prefix of the full episode's
    n = len(still.traces["x"])
    assert np.array_equal(still.traces["x"], full.traces["x"][:n])


def test_the_topple_stop_ends_the_episode_at_the_first_step_past_its_tilt(config) -> None:
    """topple_tilt_deg > 0 ends the episode (``toppled``) at the first control step whose
    tilt exceeds it, with the distance so far as the reward; 0 never does."""
    from creps_ros.sim.episode import Termination

    limit = 10.0          # a climb tilts past 10 deg; a real topple is past 90
    off = rollout(CLIMB, seed=0, config=config)
    tilts = np.degrees(off.traces["tilt"])
    first = int(np.argmax(tilts > limit))
    assert tilts[first] > limit and off.terminated != Termination.TOPPLED
    on = rollout(CLIMB, seed=0, config=config.replace(episode={"topple_tilt_deg": limit}))
    assert on.terminated == Termination.TOPPLED
    assert len(on.traces["time"]) == first + 1
    assert np.array_equal(on.traces["tilt"], off.traces["tilt"][:first + 1])
    assert on.distance == pytest.approx(on.traces["x"][-1] - on.traces["x"][0], abs=0.05)
