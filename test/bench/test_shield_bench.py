"""The tilt shield on the embedded robot without ROS (creps_ros.bench.shield): a rear-up
on the pallet is caught by the controller's loop and the learner records the episode as
shielded; the same episode without the shield tips over. Deterministic: simulated time
only, one seeded robot."""

from __future__ import annotations

import numpy as np
import pytest

from creps_ros.bench.shield import REAR_UPS, Drive, make_loop, run_episode
from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.real_episode import EpisodeMeter, record_real_episode
from creps_ros.learning.store import LearnerStore
from creps_ros.sim.robot import SimulatedRobot

pytestmark = pytest.mark.slow

#: 6 s of driving reach the climb on sim_rover seed 10 (the rear-up is at ~4 s)
DRIVE = Drive(duration=6.0, hold=1.0)


def episode(shield: bool, meter: EpisodeMeter | None = None):
    robot = SimulatedRobot(seed=10)
    loop = make_loop(shield=shield)
    try:
        return run_episode(robot, loop, REAR_UPS["climb_rear_1.0"], DRIVE, meter)
    finally:
        loop.close()
        robot.close()


def test_a_rear_up_is_caught_and_recorded_as_shielded(tmp_path):
    off = episode(False)
    assert off.outcome == "unsafe" and off.unsafe["cause"] == "tip_over"
    assert off.latch_time is None

    meter = EpisodeMeter()
    on = episode(True, meter)
    assert on.outcome == "shielded", on.summary()
    assert on.unsafe is None and on.peak_tilt < 45.0          # no tip-over
    assert on.latch_time is not None and on.latch_time < off.unsafe["time"]
    assert meter.shield is not None

    learner = Learner(LearnerStore(tmp_path), CrepsSettings(min_expected=(0.8, 0.9)),
                      LinearGaussianPolicy(np.zeros(6), np.eye(6)), 0)
    m = meter.finish((on.distance, 0.0), speed=DRIVE.speed, duration=DRIVE.duration)
    out = record_real_episode(learner, "it0-c0-a", list(REAR_UPS["climb_rear_1.0"]), m,
                              on.abort_reason)
    assert out.record.aborted.startswith("shielded: tilt shield latched")
    assert out.record.extra["outcome"] == "shielded"
    assert learner.pending_real_episodes() == []              # never in an update
