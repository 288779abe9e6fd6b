"""Perception: laser scans -> octomap -> terrain height ahead of the robot body.

Pure Python (numpy + octomap-python): no rclpy, no pybullet. The ROS flipper controller
and the PyBullet simulator use the same code, so the policy's "height ahead" state means
the same thing on the robot and in simulation. Conventions: REP-103 axes (z up),
quaternions (x, y, z, w); see :mod:`.frames` and :mod:`.terrain_map`.
"""

from .frames import (
    Pose,
    compose_poses,
    inverse_transform_points,
    points_in_box,
    quaternion_from_euler,
    quaternion_multiply,
    quaternion_to_matrix,
    transform_points,
    yaw_from_quaternion,
)
from .terrain_map import (
    ExactHeightSource,
    HeightQuery,
    HeightSource,
    HeightStatus,
    InsertStats,
    ProbeConfig,
    TerrainMap,
    TerrainMapConfig,
    probe_point,
)

__all__ = [
    "ExactHeightSource",
    "HeightQuery",
    "HeightSource",
    "HeightStatus",
    "InsertStats",
    "Pose",
    "ProbeConfig",
    "TerrainMap",
    "TerrainMapConfig",
    "compose_poses",
    "inverse_transform_points",
    "points_in_box",
    "probe_point",
    "quaternion_from_euler",
    "quaternion_multiply",
    "quaternion_to_matrix",
    "transform_points",
    "yaw_from_quaternion",
]
