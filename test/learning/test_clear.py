"""The robot's "clear" stop: the simulator's rule on the learner's messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from creps_ros.core import task
from creps_ros.learning.clear import ClearRule, ClearWatch

RULE = ClearRule(distance=3.0, settle_time=0.5)
SPEED = 0.3


def drive(watch: ClearWatch, t0: float, t1: float, d0: float, speed: float = SPEED,
          pitch=lambda t: 0.01, front=0.2, policy_ran: bool = True, dt: float = 0.02) -> float:
    """Feed odometry and states from t0 to t1; the last time fed."""
    t = t0
    for t in np.arange(t0, t1 + 1e-9, dt):
        watch.on_distance(t, d0 + speed * (t - t0))
        watch.on_state(t, pitch(t), front, -0.1, policy_ran)
    return float(t)


def test_steady_driving_past_the_line_is_clear_at_the_measured_speed():
    w = ClearWatch(RULE, SPEED)
    t = drive(w, 0.0, 1.0, 3.05, speed=0.29)
    assert w.clear(t) == pytest.approx(0.29)


@pytest.mark.parametrize("case", ["short_of_the_line", "not_settled", "pitching", "too_slow",
                                  "safe_pose", "disabled"])
def test_anything_but_steady_driving_past_the_line_is_not_clear(case):
    rule = ClearRule(distance=0.0) if case == "disabled" else RULE
    w = ClearWatch(rule, SPEED)
    kwargs = {"pitching": {"pitch": lambda t: 0.01 * math.sin(20 * t)},
              "too_slow": {"speed": 0.25}, "safe_pose": {"policy_ran": False}}.get(case, {})
    start = 2.5 if case == "short_of_the_line" else 3.05
    t1 = 0.3 if case == "not_settled" else 1.0
    t = drive(w, 0.0, t1, start, **kwargs)
    assert w.clear(t) is None


def test_a_flipper_command_that_moves_is_not_steady():
    w = ClearWatch(RULE, SPEED)
    t = 0.0
    for t in np.arange(0.0, 1.0, 0.02):
        w.on_distance(t, 3.05 + SPEED * t)
        w.on_state(t, 0.01, 0.2 + 0.05 * t, -0.1, True)
    assert w.clear(t) is None


def test_the_rest_of_the_episode_counts_at_the_measured_speed():
    assert task.extrapolated_distance(3.2, 0.29, 18.0) == pytest.approx(3.2 + 0.29 * 18.0)
    assert task.extrapolated_distance(3.2, 0.29, -1.0) == 3.2


def test_the_rule_refuses_nonsense():
    with pytest.raises(ValueError):
        ClearRule(distance=math.nan)
    with pytest.raises(ValueError):
        ClearRule(distance=3.0, settle_time=0.0)


def test_the_simulators_clear_distance_is_where_its_own_clear_stop_fires():
    """A crossing rollout stops "clear" only once its base has passed the line that
    clear_distance reports as a distance from the start (up to the start jitter), and
    the robot's rule gives that stop at that rollout's end."""
    from creps_ros.sim.config import load_config
    from creps_ros.sim.episode import clear_distance, rollout
    from creps_ros.sim.references import CLIMB

    cfg = load_config()
    r = rollout(CLIMB, seed=0, config=cfg)
    assert str(r.terminated) == "clear"
    x = r.traces["x"]
    travelled = x[-1] - x[0]
    line = clear_distance(cfg)
    assert line - 2 * cfg.episode.start_x_jitter < travelled
    # the rollout's last settle time, fed to the robot's rule, is clear at its speed
    w = ClearWatch(ClearRule(distance=travelled - 1e-9,
                             settle_time=cfg.episode.settle_time), cfg.episode.speed)
    for k in range(len(x)):
        t = float(r.traces["time"][k])
        w.on_distance(t, float(x[k] - x[0]))
        w.on_state(t, float(r.traces["pitch"][k]), float(r.traces["front_cmd"][k]),
                   float(r.traces["rear_cmd"][k]), True)
    speed = w.clear(float(r.traces["time"][-1]))
    assert speed is not None and abs(speed - cfg.episode.speed) <= cfg.episode.steady_speed
