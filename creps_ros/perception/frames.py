"""Poses, quaternions and point-cloud frame changes (numpy only).

Both the ROS driver and the simulator deliver laser points in the *sensor* frame; the
octomap lives in a fixed world frame (``odom`` / ``map``). The helpers here move whole
scans between frames in one vectorised step, so the robot and the simulator share them.

Conventions (REP-103 / ROS):

* world frame: x forward, y left, z up (gravity along -z);
* quaternions are ``(x, y, z, w)`` -- the order of ``geometry_msgs/Quaternion``;
  they are normalised on use, a zero or non-finite quaternion is a ``ValueError``;
* a :class:`Pose` maps child-frame coordinates into the parent frame:
  ``p_parent = R(orientation) @ p_child + position``;
* Euler angles are the ROS ``rpy`` convention: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from creps_ros.common.rotations import yaw_of

IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)


class Pose(NamedTuple):
    """A rigid transform: ``position`` (3,) and ``orientation`` quaternion (x, y, z, w).

    A plain ``(position, quaternion)`` tuple is accepted wherever a ``Pose`` is.
    """

    position: ArrayLike
    orientation: ArrayLike = IDENTITY_QUATERNION

    @classmethod
    def from_xyz_rpy(
        cls, x: float, y: float, z: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0
    ) -> Pose:
        """Build a pose from a position and ROS roll/pitch/yaw [rad] (handy in tests and sims)."""
        return cls(np.array([x, y, z], dtype=float), quaternion_from_euler(roll, pitch, yaw))


def as_position(position: ArrayLike, name: str = "position") -> np.ndarray:
    """Return ``position`` as a finite float array of shape (3,) or raise ``ValueError``."""
    arr = np.asarray(position, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def normalize_quaternion(q: ArrayLike) -> np.ndarray:
    """Return the unit quaternion (x, y, z, w) for ``q`` (shape (4,) or (M, 4)).

    Raises ``ValueError`` for a wrong shape, non-finite entries or a (near) zero norm,
    because silently using an arbitrary rotation would misplace every point of a scan.
    """
    arr = np.asarray(q, dtype=float)
    if arr.shape[-1:] != (4,) or arr.ndim > 2:
        raise ValueError(
            f"quaternion must have shape (4,) or (M, 4) as (x, y, z, w), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("quaternion must be finite")
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("quaternion has (near) zero norm")
    return arr / norm


def quaternion_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrix (3, 3) -- or (M, 3, 3) for (M, 4) input -- of quaternion(s) (x, y, z, w)."""
    x, y, z, w = np.moveaxis(normalize_quaternion(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rot = np.stack(
        [
            np.stack([1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)], axis=-1),
            np.stack([2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)], axis=-1),
            np.stack([2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)], axis=-1),
        ],
        axis=-2,
    )
    return rot


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of ROS roll/pitch/yaw [rad] (``Rz(yaw) Ry(pitch) Rx(roll)``)."""
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quaternion_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (x, y, z, w): rotate by ``b`` first, then ``a``."""
    ax, ay, az, aw = normalize_quaternion(a)
    bx, by, bz, bw = normalize_quaternion(b)
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def yaw_from_quaternion(q: ArrayLike) -> float:
    """Heading [rad] of the body x axis projected onto the horizontal plane.

    This is the ROS yaw (``atan2(R[1,0], R[0,0])``). It is what places the look-ahead probe,
    so pitching or rolling the body never moves the probe sideways. Undefined (returns the
    ``atan2(0, 0)`` value 0) only when the body x axis points straight up or down.
    """
    return yaw_of(normalize_quaternion(q).tolist())


def compose_poses(parent: Pose | tuple, child: Pose | tuple) -> Pose:
    """``parent * child``: e.g. world<-base composed with base<-sensor gives world<-sensor."""
    p_pos = as_position(parent[0], "parent position")
    c_pos = as_position(child[0], "child position")
    rot = quaternion_to_matrix(parent[1])
    return Pose(rot @ c_pos + p_pos, quaternion_multiply(parent[1], child[1]))


def as_points(points: ArrayLike, name: str = "points") -> np.ndarray:
    """Return ``points`` as a float64 array of shape (N, 3) or raise ``ValueError``.

    Non-finite values are kept (callers decide whether to drop them); only the shape is
    checked, because a transposed (3, N) cloud or a flat list is a caller bug worth a clear
    message rather than a garbage map.
    """
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got shape {arr.shape}")
    return arr


def transform_points(points: ArrayLike, pose: Pose | tuple) -> np.ndarray:
    """Map (N, 3) points from a child frame (e.g. the sensor) into the pose's parent frame.

    ``pose`` is the child frame's pose in the parent frame (``position``, quaternion
    ``(x, y, z, w)``). NaN/inf points stay NaN/inf (rows are independent), so a non-dense
    ``PointCloud2`` can be transformed first and filtered later.
    """
    pts = as_points(points)
    position = as_position(pose[0], "pose position")
    rot = quaternion_to_matrix(pose[1])
    return pts @ rot.T + position


def inverse_transform_points(points: ArrayLike, pose: Pose | tuple) -> np.ndarray:
    """Map (N, 3) points from the pose's parent frame into its child frame (inverse of above)."""
    pts = as_points(points)
    position = as_position(pose[0], "pose position")
    rot = quaternion_to_matrix(pose[1])
    return (pts - position) @ rot


def points_in_box(points: ArrayLike, box_pose: Pose | tuple, half_extents: ArrayLike) -> np.ndarray:
    """Boolean mask of the (N, 3) points inside an oriented box (centre pose, half extents).

    Meant for self-filtering: drop returns on the robot's own links (flippers, body) before
    they enter the map, which would otherwise read the robot itself as terrain.
    """
    half = np.asarray(half_extents, dtype=float)
    if half.shape != (3,) or np.any(half < 0):
        raise ValueError(f"half_extents must be 3 non-negative numbers, got {half}")
    local = inverse_transform_points(points, box_pose)
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(local) <= half, axis=1)
