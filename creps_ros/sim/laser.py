"""A simulated laser scanner: PyBullet ``rayTestBatch`` -> points in the sensor frame.

The points go through exactly the perception code the robot runs
(:class:`creps_ros.perception.terrain_map.TerrainMap`), so the height ahead the
policy sees in simulation is computed the same way as on the rover. Misses are
NaN rows, as a real scanner reports no return; range noise is optional and seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from creps_ros.perception.frames import Pose, quaternion_to_matrix
from creps_ros.perception.synthetic_scan import fan_directions

#: PyBullet's MAX_RAY_INTERSECTION_BATCH_SIZE
_BATCH = 16384


@dataclass(frozen=True)
class LaserConfig:
    """Fan of rays in the sensor frame (x forward, z up; negative elevation looks down)."""

    n_azimuth: int = 64
    n_elevation: int = 24
    azimuth_deg: tuple[float, float] = (-60.0, 60.0)
    elevation_deg: tuple[float, float] = (-70.0, -3.0)
    max_range: float = 4.0
    #: rays start this far out: the scanner's own housing is inside this radius, and real
    #: scanners have a minimum range too
    min_range: float = 0.06
    range_noise: float = 0.0


class SimulatedLaser:
    """Casts the fan from a link's world pose; returns (points_sensor, sensor_pose)."""

    def __init__(self, client, body_id: int, link_index: int, config: LaserConfig | None = None,
                 rng: np.random.Generator | None = None, ignore_body: bool = False) -> None:
        self.client = client
        self.body_id = int(body_id)
        self.link_index = int(link_index)
        self.config = config or LaserConfig()
        self.rng = rng
        self.ignore_body = ignore_body
        c = self.config
        self.directions = fan_directions(
            c.n_azimuth, c.n_elevation, tuple(np.radians(c.azimuth_deg)),
            tuple(np.radians(c.elevation_deg)))

    def sensor_pose(self) -> Pose:
        if self.link_index < 0:
            pos, orn = self.client.getBasePositionAndOrientation(self.body_id)
        else:
            state = self.client.getLinkState(self.body_id, self.link_index,
                                             computeForwardKinematics=True)
            pos, orn = state[4], state[5]  # URDF link frame, not the centre of mass
        return Pose(np.asarray(pos, dtype=float), np.asarray(orn, dtype=float))

    def scan(self) -> tuple[np.ndarray, Pose]:
        pose = self.sensor_pose()
        rot = quaternion_to_matrix(pose.orientation)
        dirs_world = self.directions @ rot.T
        c = self.config
        start = pose.position + c.min_range * dirs_world
        end = pose.position + c.max_range * dirs_world
        fractions = np.full(len(dirs_world), np.nan)
        for lo in range(0, len(dirs_world), _BATCH):
            hits = self.client.rayTestBatch(start[lo:lo + _BATCH].tolist(),
                                            end[lo:lo + _BATCH].tolist())
            for i, hit in enumerate(hits):
                uid, frac = hit[0], hit[2]
                if uid < 0 or (self.ignore_body and uid == self.body_id):
                    continue
                fractions[lo + i] = frac
        ranges = c.min_range + fractions * (c.max_range - c.min_range)
        if c.range_noise > 0 and self.rng is not None:
            ranges = ranges + self.rng.normal(0.0, c.range_noise, size=ranges.shape)
        return self.directions * ranges[:, None], pose
