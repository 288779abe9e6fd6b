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
