"""One real episode without ROS: the session fed poses and controller states as the node
feeds them, its speed commands and its record checked, for each way an episode ends."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.episode_session import (
    CANCELLED,
    OPERATOR,
    EpisodeHooks,
    EpisodeSession,
    EpisodeSettings,
)
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.store import LearnerStore

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)
NO_CHECKS = EpisodeSettings(reset_settle_time=0.5, tick_timeout=0.0, max_tick_gap=0.0,
                            max_safe_pose_time=5.0)


class Robot:
    """The robot's side of an episode on a clock of its own: ``tick`` moves the clock on
    by ``dt``, the robot by the last commanded speed, and reports a pose and a controller
    state of that stamp."""

    def __init__(self, learner: Learner) -> None:
        self.t, self.x, self.speeds = 0.0, 0.0, []
        self.active = learner.propose().issued("0123456789abcdef")
        self.changes = 0
        self.session = EpisodeSession(self.speeds.append, lambda: self.t)

    def bound(self):
        return self.active, self.changes

    def tick(self, dt: float = 0.05, shielded: bool = False, pitch: float = 0.0) -> None:
        self.x += (self.speeds[-1] if self.speeds else 0.0) * dt
        self.t += dt
        stamp = round(self.t * 1e9)
        self.session.on_pose(stamp, (self.x, 0.0, 0.0))
        self.session.on_state(stamp, pitch, True, shielded, False, 0.1, 0.2)


@pytest.fixture
def learner(tmp_path) -> Learner:
    policy = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    return Learner(LearnerStore(tmp_path), SETTINGS, policy, 0)


def run(robot: Robot, learner: Learner, settings=NO_CHECKS, reset=None, drive=None,
        duration: float = 1.0, **hooks):
    """The episode on a thread while ``drive(robot)`` plays the robot (default: ticks
    until the episode ends)."""
    out = {}
    hooks = EpisodeHooks(bound=robot.bound, reset=reset, **hooks)
    thread = threading.Thread(target=lambda: out.update(outcome=robot.session.run(
        learner, 0.3, duration, settings, hooks, owner="goal")))
    thread.start()
    if drive is not None:
        drive(robot, thread)
    while thread.is_alive():   # the robot's clock runs on
        robot.tick()
        thread.join(0.002)
    return out["outcome"]


def test_an_episode_drives_its_duration_and_is_recorded_as_measured(learner):
    robot = Robot(learner)
    feedback = []
    outcome = run(robot, learner, reset=lambda: 0, feedback=lambda *f: feedback.append(f))
    assert outcome.success, outcome.message
    (rec,) = learner.episodes
    assert rec.candidate_id == robot.active.id
    assert np.array_equal(rec.omega, np.asarray(robot.active.omega))
    # started at the first tick at or after the settle time, 0.3 m/s for 1 s: reward ~1
    assert rec.reward == pytest.approx(1.0, abs=0.06)
    assert robot.speeds[0] == 0.3 and robot.speeds[-1] == 0.0
    assert feedback and all(f[1] >= 0.0 for f in feedback)
    assert not robot.session.recording and robot.session.drive is None


def test_the_tilt_shield_stops_the_episode_and_it_counts_as_shielded(learner):
    robot = Robot(learner)

    def rear_up(robot, thread):
        while robot.session.drive is None or not robot.session.recording:
            robot.tick()
            thread.join(0.002)
        robot.tick(pitch=-0.6, shielded=True)

    outcome = run(robot, learner, drive=rear_up)
    (rec,) = learner.episodes
    assert not outcome.success and rec.aborted.startswith("shielded: ")
    assert "pitch -34.4 deg" in rec.aborted and rec.extra["outcome"] == "shielded"
    assert robot.speeds[-1] == 0.0 and learner.pending_real_episodes() == []


@pytest.mark.parametrize("why", [OPERATOR, CANCELLED])
def test_a_stop_before_the_drive_starts_records_nothing(learner, why):
    robot = Robot(learner)
    robot.session.stop(why)            # no episode: not acknowledged
    assert not robot.session.stop(why)

    def stop_in_settle(robot, thread):
        while not robot.session.running:
            thread.join(0.002)      # it waits for the settle time on a clock that stands
        assert robot.session.stop(why, owner="goal")
        assert not robot.session.stop(why, owner="another goal")

    outcome = run(robot, learner, reset=lambda: 10**12, drive=stop_in_settle,
                  settings=NO_CHECKS)
    assert not outcome.success and why in outcome.message and learner.episodes == []


def test_no_tick_for_tick_timeout_ends_the_episode_as_aborted(learner):
    robot = Robot(learner)
    settings = EpisodeSettings(tick_timeout=0.1, max_tick_gap=0.0)

    def silent(robot, thread):
        thread.join(30.0)

    outcome = run(robot, learner, settings=settings, drive=silent)
    (rec,) = learner.episodes
    assert not outcome.success and "no tick" in rec.aborted
    assert "the drive did not start" in rec.aborted and robot.speeds == [0.0]


@pytest.mark.parametrize("step,what", [(5.0, "forward"), (-30.0, "back")])
def test_a_jump_of_the_robots_clock_ends_the_episode_as_aborted(learner, step, what):
    """A step back was: no tick reached the drive until the clock had caught up, so the
    rover drove on without commands and the episode counted."""
    robot = Robot(learner)
    settings = EpisodeSettings(tick_timeout=0.0, max_tick_gap=1.0)

    def jump(robot, thread):
        while not robot.session.recording:
            robot.tick()
            thread.join(0.002)
        robot.tick(dt=step)

    outcome = run(robot, learner, settings=settings, drive=jump, duration=30.0)
    (rec,) = learner.episodes
    assert not outcome.success and f"clock jumped {what}" in rec.aborted
    assert robot.speeds[-1] == 0.0


def test_the_active_policy_changing_during_the_episode_aborts_it(learner):
    robot = Robot(learner)

    def change(robot, thread):
        while not robot.session.recording:
            robot.tick()
            thread.join(0.002)
        robot.changes += 1

    run(robot, learner, drive=change)
    (rec,) = learner.episodes
    assert "not the active one throughout" in rec.aborted


def test_refusals_before_the_rover_moves(learner):
    robot = Robot(learner)
    robot.active = None
    assert run(robot, learner).message == "no active certified policy"
    robot = Robot(learner)
    assert run(robot, learner, reset=lambda: "the reset failed: no answer").message == (
        "the reset failed: no answer")
    assert learner.episodes == [] and robot.speeds == []


def test_feedback_time_is_the_last_ticks_and_never_passes_the_duration(learner):
    """The robot's clock may run past the episode's end before the tick that ends it
    arrives (a busy machine, a late message): the feedback reports the time of the last
    tick, at most the duration, not the clock's."""
    robot = Robot(learner)
    feedback = []

    def late_end(robot, thread):
        while not robot.session.recording:
            robot.tick()
            thread.join(0.002)
        robot.tick(dt=0.5)
        robot.t += 100.0                     # the clock runs on, no tick comes
        n = len(feedback)
        while len(feedback) < n + 3:
            thread.join(0.01)

    outcome = run(robot, learner, drive=late_end,
                  feedback=lambda *f: feedback.append(f))
    assert outcome.success, outcome.message
    times = [f[0] for f in feedback]
    assert times == sorted(times) and times[-1] <= 1.0
    assert max(times) >= 0.5                 # the tick at 0.5 s into the episode


def test_the_first_feedback_has_the_start_ticks_pitch_not_nan(learner):
    """Was: the start tick's controller state came before the recording started, so its
    pitch was not kept and the first feedback said NaN until the next state."""
    robot = Robot(learner)
    feedback = []

    def start_then_hold(robot, thread):
        while not robot.session.recording:
            robot.tick(pitch=0.25)
            thread.join(0.002)
        while not feedback:                  # no tick after the start one yet
            thread.join(0.005)

    outcome = run(robot, learner, drive=start_then_hold,
                  feedback=lambda *f: feedback.append(f))
    assert outcome.success, outcome.message
    elapsed, distance, pitch = feedback[0]
    assert (elapsed, distance, pitch) == (0.0, 0.0, 0.25)
