import math

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils.bullet_client import BulletClient

from creps_ros.common.rotations import pitch_of
from creps_ros.sim.config import RoverConfig, SimConfig
from creps_ros.sim.episode import SafeTraversalEpisode
from creps_ros.sim.rover import FLIPPER_JOINTS, Rover


@pytest.fixture()
def world():
    c = BulletClient(connection_mode=pb.DIRECT)
    c.setGravity(0, 0, -9.81)
    c.createMultiBody(0.0, c.createCollisionShape(pb.GEOM_PLANE), -1, [0, 0, 0])
    rover = Rover(c, RoverConfig(), (0.0, 0.0, 0.0925))
    yield c, rover
    c.disconnect()


def _contacts_between(c, rover, a: int, b: int) -> int:
    c.performCollisionDetection()
    return len(c.getContactPoints(rover.body_id, rover.body_id, a, b))


def test_no_self_contact_in_the_home_pose(world) -> None:
    c, rover = world
    c.performCollisionDetection()
    assert c.getContactPoints(rover.body_id, rover.body_id) == ()


def test_flipper_self_collision_is_detected_not_passed_through(world) -> None:
    # Front-left and rear-left flippers share a plane: swung towards each other (past the
    # joint limits, which is the only way to get there) they must collide.
    c, rover = world
    front, rear = rover.links.flippers
    rover.set_flipper_angles(2.9, 2.9)
    assert _contacts_between(c, rover, front, rear) > 0
    # ...on both sides: each side of a pair link is a part of its compound shape.
    c.performCollisionDetection()
    sides = {math.copysign(1.0, p[5][1])
             for p in c.getContactPoints(rover.body_id, rover.body_id, front, rear)}
    assert sides == {1.0, -1.0}


def test_joint_names_map_to_the_flipper_links(world) -> None:
    _c, rover = world
    assert rover.joint_names == FLIPPER_JOINTS
    # One link per pair: both front joints drive the front link, both rear the rear.
    front, rear = rover.links.flippers
    assert [rover.joint_index(n) for n in FLIPPER_JOINTS] == [front, front, rear, rear]


@pytest.mark.parametrize("pair", ["front", "rear"])
def test_positive_flipper_angle_raises_the_tip(world, pair: str) -> None:
    c, rover = world
    tip = rover.links.tips[0 if pair == "front" else 1]
    rover.set_flipper_angles(0.0, 0.0)
    z0 = c.getLinkState(rover.body_id, tip)[4][2]
    x0 = c.getLinkState(rover.body_id, tip)[4][0]
    rover.set_flipper_angles(0.5, 0.5)
    z1 = c.getLinkState(rover.body_id, tip)[4][2]
    assert z1 - z0 == pytest.approx(0.35 * math.sin(0.5), abs=1e-6)
    # The front tip is ahead of the body, the rear tip behind it.
    assert (x0 > 0) == (pair == "front")


def test_pitch_is_positive_nose_down() -> None:
    quat = pb.getQuaternionFromEuler([0.0, 0.2, 0.0])
    assert pitch_of(quat) == pytest.approx(0.2)
    # Nose down: the body x axis points below the horizon.
    rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
    assert rot[2, 0] < 0


def test_flat_driving_follows_the_track_speed() -> None:
    cfg = SimConfig().replace(terrain={"kind": "flat"}, episode={"duration": 5.0})
    env = SafeTraversalEpisode(cfg)
    try:
        obs = env.reset(seed=0)
        done = False
        while not done:
            obs, done = env.step(0.0, 0.0)
        res = env.result()
    finally:
        env.close()
    # 1 s ramp: 0.15 m, then 4 s at 0.3 m/s.
    assert res.distance == pytest.approx(0.15 + 4 * 0.3, rel=0.03)
    assert res.peaks["tilt_deg"] < 1.0


def test_flippers_obey_the_speed_limit() -> None:
    cfg = SimConfig().replace(terrain={"kind": "flat"}, episode={"duration": 1.0})
    env = SafeTraversalEpisode(cfg)
    try:
        env.reset(seed=0)
        done = False
        while not done:
            _obs, done = env.step(1.5, -1.0)
        res = env.result()
    finally:
        env.close()
    ang = res.traces["flipper_angles"]
    rate = np.abs(np.diff(ang, axis=0)) / env.control_dt
    assert rate.max() <= 0.8 * 1.15
    assert ang[-1, 0] == pytest.approx(0.8, abs=0.1)
