"""An episode on the robot is scored by the task's one definition."""

from __future__ import annotations

import math

import pytest

from creps_ros.core import task
from creps_ros.learning.real_episode import EpisodeMeter


def test_reward_is_the_distance_along_the_start_heading_over_the_commanded_one():
    meter = EpisodeMeter()
    meter.start((1.0, 2.0, 0.5))
    # 2 m along the heading and 1 m sideways
    end = (1.0 + 2 * math.cos(0.5) - math.sin(0.5), 2.0 + 2 * math.sin(0.5) + math.cos(0.5))
    m = meter.finish(end, speed=0.2, duration=20.0)
    assert m.distance == pytest.approx(2.0, abs=1e-12)
    assert m.reward == pytest.approx(0.5, abs=1e-12)
    assert m.reward == task.traverse_reward(m.distance, 0.2, 20.0)
    assert m.safe and m.within_limits == 1.0 and m.constraints == [1.0, 1.0]


def test_events_and_saturation_give_the_constraints():
    meter = EpisodeMeter(keep_events=2)
    meter.start((0.0, 0.0, 0.0))
    for flag in (0.0, 1.0, 0.0, 0.0):
        meter.on_saturation(flag)
    for k in range(3):
        meter.on_unsafe_event({"cause": "tip_over", "k": k})
    m = meter.finish((0.3, 0.0), speed=0.3, duration=10.0)
    assert not m.safe and m.n_events == 3 and [e["k"] for e in m.events] == [0, 1]
    assert m.within_limits == 0.75 and m.constraints == [0.0, 0.75]


def test_start_forgets_the_previous_episode():
    meter = EpisodeMeter()
    meter.on_unsafe_event({"cause": "x"})
    meter.on_saturation(1.0)
    meter.start((0.0, 0.0, 0.0))
    m = meter.finish((0.0, 0.0), speed=1.0, duration=1.0)
    assert m.safe and m.within_limits == 1.0 and m.reward == 0.0


@pytest.mark.parametrize("end, speed", [((1e308, 0.0), 1e-300),   # not finite
                                        ((-7e70, 0.0), 0.3),        # huge, finite
                                        ((31.0, 0.0), 0.1)])        # 10.3x the commanded
def test_a_reward_that_is_not_plausible_is_refused(end, speed):
    meter = EpisodeMeter()
    meter.start((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="not plausible"):
        meter.finish(end, speed=speed, duration=30.0)


def test_distance_and_pitch_so_far_for_the_feedback():
    meter = EpisodeMeter()
    meter.start((1.0, 0.0, 0.0))
    assert meter.distance((1.5, 3.0)) == pytest.approx(0.5) and math.isnan(meter.pitch)
    meter.on_pitch(0.2)
    meter.on_pitch(math.nan)                 # not a pitch: the last good one stays
    assert meter.pitch == 0.2
    meter.start((0.0, 0.0, 0.0))
    assert math.isnan(meter.pitch)


def test_an_episode_is_recorded_as_measured_or_as_aborted(tmp_path):
    import numpy as np

    from creps_ros.core.gaussian import LinearGaussianPolicy
    from creps_ros.core.search import CrepsSettings
    from creps_ros.learning.learner_state import Learner
    from creps_ros.learning.real_episode import record_real_episode
    from creps_ros.learning.store import LearnerStore

    learner = Learner(LearnerStore(tmp_path), CrepsSettings(min_expected=(0.8, 0.9)),
                      LinearGaussianPolicy(np.zeros(6), np.eye(6)), 0)
    meter = EpisodeMeter()
    meter.start((0.0, 0.0, 0.0))
    m = meter.finish((3.0, 0.0), speed=0.3, duration=10.0)
    ok = record_real_episode(learner, "it0-c0-a", [0.0] * 6, m, None)
    assert ok.success and ok.aborted is None and ok.record.reward == m.reward
    assert ok.message.startswith(f"episode {ok.record.episode_id}: reward 1.000")
    cut = record_real_episode(learner, "it0-c1-b", [0.0] * 6, m, "operator: stopped")
    assert not cut.success and cut.aborted == "operator: stopped" == cut.record.aborted
    assert "recorded as aborted" in cut.message and cut.record.extra["distance"] == 3.0
    lost = record_real_episode(learner, "it0-c2-c", [0.0] * 6, None, "odometry: jump")
    assert lost.record.reward == 0.0 and lost.record.constraints == [0.0, 0.0]
    assert [e.episode_id for e in learner.pending_real_episodes()] == [ok.record.episode_id]
    with pytest.raises(ValueError, match="already has an episode"):
        record_real_episode(learner, "it0-c0-a", [0.0] * 6, m, None)


def test_an_episode_of_another_speed_or_duration_is_refused_until_the_update(tmp_path):
    """The rewards of one update compare: each is a fraction of speed x duration."""
    import numpy as np

    from creps_ros.core.gaussian import LinearGaussianPolicy
    from creps_ros.core.search import CrepsSettings
    from creps_ros.learning.learner_state import Learner
    from creps_ros.learning.real_episode import record_real_episode
    from creps_ros.learning.store import LearnerStore

    learner = Learner(LearnerStore(tmp_path), CrepsSettings(min_expected=(0.8, 0.9)),
                      LinearGaussianPolicy(np.zeros(6), np.eye(6)), 0)
    assert learner.setting_refusal(0.3, 30.0) is None          # nothing pending
    meter = EpisodeMeter()
    for k, (speed, duration) in enumerate(((0.3, 30.0), (0.3, 30.0))):
        meter.start((0.0, 0.0, 0.0))
        m = meter.finish((3.0, 0.0), speed=speed, duration=duration)
        assert record_real_episode(learner, f"it0-c{k}-a", [0.1 * k] * 6, m, None).success
    assert learner.setting_refusal(0.3, 30.0) is None
    why = learner.setting_refusal(0.3, 10.0)
    assert why is not None and "ran at 0.3 m/s for 30 s" in why and "10 s" in why
    assert learner.setting_refusal(0.5, 30.0) is not None
    learner.update()
    assert learner.setting_refusal(0.3, 10.0) is None          # a new update's first


def test_a_shielded_episode_is_its_own_outcome_and_never_in_an_update(tmp_path):
    import numpy as np

    from creps_ros.core.gaussian import LinearGaussianPolicy
    from creps_ros.core.search import CrepsSettings
    from creps_ros.learning.learner_state import Learner
    from creps_ros.learning.real_episode import (
        SHIELDED,
        is_shielded,
        record_real_episode,
        shield_abort_reason,
    )
    from creps_ros.learning.store import LearnerStore

    learner = Learner(LearnerStore(tmp_path), CrepsSettings(min_expected=(0.8, 0.9)),
                      LinearGaussianPolicy(np.zeros(6), np.eye(6)), 0)
    meter = EpisodeMeter()
    meter.start((0.0, 0.0, 0.0), time=10.0)
    assert meter.on_shield("tilt 36 deg", 14.0) and not meter.on_shield("again", 14.1)
    assert meter.shield == ("tilt 36 deg", 14.0)
    m = meter.finish((0.6, 0.0), speed=0.3, duration=30.0)
    reason = shield_abort_reason("tilt 36 deg")
    assert is_shielded(reason) and not is_shielded("operator: stopped")
    assert not is_shielded(None)
    out = record_real_episode(learner, "it0-c0-a", [0.0] * 6, m, reason)
    assert not out.success and out.aborted == reason
    assert out.record.extra["outcome"] == SHIELDED and out.record.constraints[0] == 1.0
    # an unsafe event despite the shield: the outcome is unsafe
    meter.start((0.0, 0.0, 0.0))
    meter.on_unsafe_event({"cause": "tip_over", "value": 46.0})
    m2 = meter.finish((0.6, 0.0), speed=0.3, duration=30.0)
    out2 = record_real_episode(learner, "it0-c1-b", [0.0] * 6, m2, reason)
    assert out2.record.extra["outcome"] == "unsafe"
    assert learner.pending_real_episodes() == []
