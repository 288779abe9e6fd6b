"""A tiny analytic laser scanner for box-and-floor scenes (numpy only).

Tests and benchmarks need point clouds whose true terrain is known exactly: a flat floor,
a EUR pallet on it. Rays are intersected analytically with a ground plane and (yawed)
boxes, so the expected height at any point is ``Scene.height_at``. This is not a sensor
model of any particular lidar; it is a reference against which the octomap pipeline is
checked, and the same scene gives the exact height source for learning experiments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .frames import Pose, as_points, as_position, inverse_transform_points, quaternion_to_matrix

#: EUR 1 pallet footprint and height [m] (1200 x 800 x 144 mm).
EUR_PALLET_LENGTH = 1.2
EUR_PALLET_WIDTH = 0.8
EUR_PALLET_HEIGHT = 0.144


@dataclass(frozen=True)
class Box:
    """A solid box: centre (x, y, z), half extents (hx, hy, hz), rotated by ``yaw`` about z."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float = 0.0

    @property
    def top(self) -> float:
        """Height of the box's top face."""
        return float(self.center[2] + self.half_extents[2])

    def _to_local_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = x - self.center[0], y - self.center[1]
        return c * dx + s * dy, -s * dx + c * dy

    def covers_xy(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Mask of the (x, y) points over the box footprint (boundary included)."""
        lx, ly = self._to_local_xy(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return (np.abs(lx) <= self.half_extents[0]) & (np.abs(ly) <= self.half_extents[1])

    def ray_distances(self, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Distance along each unit ray to its first entry into the box (inf if missed)."""
        pose = Pose(np.asarray(self.center, dtype=float), _yaw_quaternion(self.yaw))
        o = inverse_transform_points(origin[None, :], pose)[0]
        d = directions @ quaternion_to_matrix(pose.orientation)  # rotate into the box frame
        half = np.asarray(self.half_extents, dtype=float)
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        t1 = (-half - o) / d
        t2 = (half - o) / d
        t_near = np.max(np.minimum(t1, t2), axis=1)
        t_far = np.min(np.maximum(t1, t2), axis=1)
        hit = (t_near <= t_far) & (t_near > 0.0)
        return np.where(hit, t_near, np.inf)


def _yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(0.5 * yaw), np.cos(0.5 * yaw)])


def eur_pallet(
    center_xy: tuple[float, float],
    yaw: float = 0.0,
    ground_z: float = 0.0,
    height: float = EUR_PALLET_HEIGHT,
) -> Box:
    """A EUR 1 pallet as a solid box standing on the ground, its 1.2 m side along ``yaw``.

    Solid on purpose: the gaps between the top boards (~4 cm) are narrower than the probe
    footprint, and a solid box keeps the expected height unambiguous.
    """
    return Box(
        center=(float(center_xy[0]), float(center_xy[1]), ground_z + 0.5 * height),
        half_extents=(0.5 * EUR_PALLET_LENGTH, 0.5 * EUR_PALLET_WIDTH, 0.5 * height),
        yaw=float(yaw),
    )


@dataclass(frozen=True)
class Scene:
    """Boxes standing on an infinite horizontal floor at ``ground_z``."""

    boxes: tuple[Box, ...] = ()
    ground_z: float = 0.0

    def ray_distances(self, origin: ArrayLike, directions: ArrayLike) -> np.ndarray:
        """Distance to the first surface along each ray (unit directions, (N, 3)); inf if none."""
        o = as_position(origin, "ray origin")
        d = as_points(directions, "ray directions")
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(d[:, 2] < -1e-12, (self.ground_z - o[2]) / d[:, 2], np.inf)
        t_ground = np.where(t_ground > 0.0, t_ground, np.inf)
        best = t_ground
        for box in self.boxes:
            best = np.minimum(best, box.ray_distances(o, d))
        return best

    def height_at(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Exact terrain height (top of the highest box covering (x, y), else the floor)."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        z = np.full(xa.shape, self.ground_z, dtype=float)
        for box in self.boxes:
            z = np.where(box.covers_xy(xa, ya), np.maximum(z, box.top), z)
        return z


def fan_directions(
    n_azimuth: int,
    n_elevation: int,
    azimuth_range: tuple[float, float] = (np.radians(-60.0), np.radians(60.0)),
    elevation_range: tuple[float, float] = (np.radians(-60.0), np.radians(-5.0)),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Unit ray directions (n_azimuth * n_elevation, 3) of a grid fan in the sensor frame.

    x forward, z up; elevation < 0 looks down. With ``rng`` the whole grid is shifted by a
    random sub-step offset, like successive sweeps of a rotating scanner.
    """
    if n_azimuth < 1 or n_elevation < 1:
        raise ValueError("a fan needs at least one azimuth and one elevation")
    az = np.linspace(azimuth_range[0], azimuth_range[1], n_azimuth)
    el = np.linspace(elevation_range[0], elevation_range[1], n_elevation)
    if rng is not None:
        az = az + rng.uniform(-0.5, 0.5) * (az[1] - az[0] if n_azimuth > 1 else 0.0)
        el = el + rng.uniform(-0.5, 0.5) * (el[1] - el[0] if n_elevation > 1 else 0.0)
    a, e = np.meshgrid(az, el, indexing="ij")
    a, e = a.ravel(), e.ravel()
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)


def simulate_scan(
    scene: Scene,
    sensor_pose: Pose | tuple,
    directions_sensor: ArrayLike,
    max_range: float = 10.0,
    range_noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Laser returns (N, 3) in the *sensor* frame; rows without a return are NaN.

    NaN rows mimic a non-dense ``PointCloud2`` (no echo within ``max_range``), so consumers
    are exercised on the same kind of input the robot delivers.
    """
    dirs = as_points(directions_sensor, "ray directions")
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = as_position(sensor_pose[0], "sensor position")
    dirs_world = dirs @ quaternion_to_matrix(sensor_pose[1]).T
    ranges = scene.ray_distances(origin, dirs_world)
    if range_noise_std > 0.0:
        if rng is None:
            raise ValueError("range noise needs an explicit numpy Generator (rng)")
        ranges = ranges + rng.normal(0.0, range_noise_std, size=ranges.shape)
    ranges = np.where(ranges <= max_range, ranges, np.nan)
    return dirs * ranges[:, None]
