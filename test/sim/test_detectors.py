import math

import numpy as np
import pybullet as pb
import pytest

from creps_ros.sim.config import SimConfig
from creps_ros.sim.detectors import HardHitDetector, tilt_from_quaternion
from creps_ros.sim.episode import SafeTraversalEpisode


def test_hard_hit_is_the_velocity_change_over_the_window() -> None:
    det = HardHitDetector(window_steps=6, dt=1 / 240)
    out = [det.update((0.3, 0.0, 0.0)) for _ in range(10)]
    assert out[-1] == 0.0
    # A change to (0, 0, -1.5) spread over 3 steps: all of it is inside the 6-step window.
    for f in (1 / 3, 2 / 3, 1.0):
        last = det.update((0.3 * (1 - f), 0.0, -1.5 * f))
    assert last == pytest.approx(math.hypot(0.3, 1.5) / 0.025)


def test_tilt_measures_the_up_axis_and_sees_upside_down() -> None:
    assert tilt_from_quaternion(pb.getQuaternionFromEuler([0.0, 0.3, 0.0])) == pytest.approx(0.3)
    assert tilt_from_quaternion(pb.getQuaternionFromEuler([0.3, 0.0, 1.0])) == pytest.approx(0.3)
    assert tilt_from_quaternion(pb.getQuaternionFromEuler([math.pi, 0.0, 0.0])) == pytest.approx(
        math.pi)


def _run(env: SafeTraversalEpisode, seconds: float) -> None:
    done = False
    while not done and env._t < seconds:
        _obs, done = env.step(0.0, 0.0)


def _flat_env(**episode) -> SafeTraversalEpisode:
    cfg = SimConfig().replace(terrain={"kind": "flat"},
                              episode={"duration": 3.0, "early_termination": False, **episode})
    return SafeTraversalEpisode(cfg)


def test_drop_onto_the_ground_is_a_hard_hit() -> None:
    env = _flat_env()
    try:
        env.reset(seed=0)
        body = env.rover.body_id
        pos, quat = env.client.getBasePositionAndOrientation(body)
        env.client.resetBasePositionAndOrientation(body, [pos[0], pos[1], pos[2] + 0.35], quat)
        _run(env, 1.5)
        res = env.result()
    finally:
        env.close()
    assert not res.safe
    assert res.first_unsafe.cause == "hard_hit"
    assert res.first_unsafe.value > SimConfig().safety.hit_limit


def test_normal_flat_driving_is_safe_with_margin() -> None:
    env = _flat_env()
    try:
        env.reset(seed=0)
        _run(env, 3.0)
        res = env.result()
    finally:
        env.close()
    assert res.safe
    assert res.peaks["hit"] < 0.5 * SimConfig().safety.hit_limit


def test_anything_touching_the_scanner_is_unsafe() -> None:
    env = _flat_env()
    try:
        env.reset(seed=0)
        c, rover = env.client, env.rover
        top = c.getLinkState(rover.body_id, rover.links.scanner)[4]
        box = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.02])
        c.createMultiBody(0.2, box, -1, [top[0], top[1], top[2] + 0.1])
        _run(env, 1.5)
        res = env.result()
    finally:
        env.close()
    assert not res.safe
    assert res.first_unsafe.cause == "scanner_contact"


def test_tilted_past_the_limit_is_a_tip_over() -> None:
    env = _flat_env()
    try:
        env.reset(seed=0)
        c, body = env.client, env.rover.body_id
        pos, _ = c.getBasePositionAndOrientation(body)
        c.resetBasePositionAndOrientation(body, [pos[0], pos[1], 0.4],
                                          pb.getQuaternionFromEuler([math.radians(60), 0, 0]))
        env.step(0.0, 0.0)
        res = env.result()
    finally:
        env.close()
    assert res.first_unsafe is not None and res.first_unsafe.cause == "tip_over"
    assert res.first_unsafe.value == pytest.approx(60.0, abs=1.0)
    assert np.isfinite(res.traces["tilt"]).all()
