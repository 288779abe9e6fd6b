"""The simulated laser feeds the robot's perception code and sees the right heights."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils.bullet_client import BulletClient

from creps_ros.perception.frames import Pose, transform_points
from creps_ros.perception.terrain_map import HeightStatus, TerrainMap
from creps_ros.sim.laser import LaserConfig, SimulatedLaser


@pytest.fixture
def world():
    c = BulletClient(connection_mode=pb.DIRECT)
    plane = c.createCollisionShape(pb.GEOM_PLANE)
    c.createMultiBody(0, plane)
    box = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.6, 0.4, 0.072])
    c.createMultiBody(0, box, basePosition=[1.4, 0.0, 0.072])  # pallet-sized step
    sensor = c.createMultiBody(0.0, -1, basePosition=[0.1, 0.0, 0.4])
    yield c, sensor
    c.disconnect()


def test_points_land_on_the_surfaces(world):
    c, sensor = world
    laser = SimulatedLaser(c, sensor, -1, LaserConfig(n_azimuth=40, n_elevation=20))
    pts, pose = laser.scan()
    assert pts.shape == (800, 3)
    world_pts = transform_points(pts[np.all(np.isfinite(pts), axis=1)], pose)
    on_box = (np.abs(world_pts[:, 0] - 1.4) < 0.58) & (np.abs(world_pts[:, 1]) < 0.38)
    np.testing.assert_allclose(world_pts[~on_box & (world_pts[:, 0] < 0.75), 2], 0.0, atol=1e-6)
    tops = world_pts[on_box & (world_pts[:, 2] > 0.1), 2]
    assert tops.size > 20
    np.testing.assert_allclose(tops, 0.144, atol=1e-6)


def test_octomap_height_ahead_agrees_with_the_exact_height(world):
    c, sensor = world
    laser = SimulatedLaser(c, sensor, -1, LaserConfig(n_azimuth=96, n_elevation=48))
    tmap = TerrainMap()
    pts, pose = laser.scan()
    tmap.insert_scan(transform_points(pts, pose), pose.position)
    base = Pose(np.array([0.3, 0.0, 0.0]), np.array([0, 0, 0, 1.0]))
    # within the map's local box (+-1 m around the sensor at x = 0.1)
    for x_probe, expected in ((0.55, 0.0), (0.7, 0.0), (0.85, 0.144), (0.95, 0.144)):
        q = tmap.height_at(x_probe, 0.0, reference_z=0.0)
        assert q.status is HeightStatus.OK
        assert q.height == pytest.approx(expected, abs=0.03)
    assert tmap.height_ahead(base).status is HeightStatus.OK


def test_misses_are_nan_and_noise_is_seeded(world):
    c, sensor = world
    cfg = LaserConfig(n_azimuth=8, n_elevation=4, elevation_deg=(5.0, 20.0), range_noise=0.01)
    up = SimulatedLaser(c, sensor, -1, cfg, rng=np.random.default_rng(0))
    pts, _ = up.scan()
    assert np.all(np.isnan(pts))  # looking up: nothing to hit
    down = LaserConfig(n_azimuth=8, n_elevation=4, range_noise=0.01)
    a = SimulatedLaser(c, sensor, -1, down, rng=np.random.default_rng(3)).scan()[0]
    b = SimulatedLaser(c, sensor, -1, down, rng=np.random.default_rng(3)).scan()[0]
    np.testing.assert_array_equal(a, b)
