"""The rover's named frames and the transforms between them, as tf2 holds them (numpy only).

Three frames: ``odom`` (the fixed world of the odometry), ``base_link`` (the body centre
on the wheel-axis height, x forward, z up) and ``laser`` (the scanner's optical centre, in
which the points come). ``odom -> base_link`` changes with every odometry message (``/tf``);
``base_link -> laser`` is the mount (``/tf_static``). A :class:`FrameTransform` is one edge
of that tree; the ROS adapters turn it into a ``geometry_msgs/TransformStamped``
(``creps_ros.nodes.conversions``). :class:`FrameTree` answers "where is frame B in frame A
at time t" from recorded edges, as a tf2 buffer would (the latest edge at or before t, no
interpolation), for tools that read bags.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from creps_ros.perception.frames import (
    Pose,
    as_position,
    compose_poses,
    normalize_quaternion,
    quaternion_from_euler,
    quaternion_to_matrix,
)

ODOM = "odom"
BASE_LINK = "base_link"
LASER = "laser"


class FrameTransform(NamedTuple):
    """``child``'s pose in ``parent`` (maps child coordinates into the parent frame) at
    ``stamp_ns``; one edge of the frame tree."""

    parent: str
    child: str
    pose: Pose
    stamp_ns: int = 0


def mount_transform(mount: Sequence[float], stamp_ns: int = 0, parent: str = BASE_LINK,
                    child: str = LASER) -> FrameTransform:
    """A sensor mount as a transform: ``mount`` is x, y, z [m] (the simulator's
    ``perception.laser_mount``) or x, y, z, roll, pitch, yaw [m, rad] (the controller's
    ``laser_mount`` parameter); ValueError for another length or a non-finite value."""
    values = [float(v) for v in mount]
    if len(values) not in (3, 6):
        raise ValueError(f"a mount is x, y, z or x, y, z, roll, pitch, yaw; got {len(values)} "
                         f"values")
    position = as_position(values[:3], "mount position")
    rpy = values[3:] or [0.0, 0.0, 0.0]
    if not np.all(np.isfinite(rpy)):
        raise ValueError(f"mount angles must be finite, got {rpy}")
    return FrameTransform(parent, child, Pose(position, quaternion_from_euler(*rpy)),
                          int(stamp_ns))


def odometry_transform(position: Sequence[float], orientation: Sequence[float],
                       stamp_ns: int, parent: str = ODOM,
                       child: str = BASE_LINK) -> FrameTransform:
    """The odometry pose (position, quaternion x, y, z, w) as the ``odom -> base_link``
    edge at the odometry's stamp, its values as they are (so /tf carries exactly what the
    odometry message does); ValueError for a non-finite or zero one."""
    normalize_quaternion(orientation)      # checks it
    return FrameTransform(parent, child, Pose(as_position(position, "odometry position"),
                                              np.asarray(orientation, dtype=float)),
                          int(stamp_ns))


def invert_pose(pose: Pose | tuple) -> Pose:
    """The inverse transform: parent coordinates into the child frame."""
    rot = quaternion_to_matrix(pose[1])
    x, y, z, w = normalize_quaternion(pose[1])
    return Pose(-(rot.T @ as_position(pose[0])), np.array([-x, -y, -z, w]))


class FrameTree:
    """Edges added as they were recorded; each child has one parent (a tree, as in tf2).
    Static edges hold at any time; a dynamic edge's value at t is the latest one stamped
    at or before t (LookupError before the first one)."""

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, Pose] = {}
        self._stamps: dict[str, list[int]] = {}
        self._poses: dict[str, list[Pose]] = {}

    def add(self, transform: FrameTransform, static: bool = False) -> None:
        parent, child = transform.parent, transform.child
        if self._parent.setdefault(child, parent) != parent:
            raise ValueError(f"frame {child!r} already has the parent "
                             f"{self._parent[child]!r}, not {parent!r}")
        if static:
            self._static[child] = transform.pose
            return
        stamps = self._stamps.setdefault(child, [])
        poses = self._poses.setdefault(child, [])
        k = bisect.bisect_right(stamps, transform.stamp_ns)
        stamps.insert(k, transform.stamp_ns)
        poses.insert(k, transform.pose)

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | set(self._parent.values())

    def _edge(self, child: str, stamp_ns: int) -> Pose:
        if child in self._static:
            return self._static[child]
        stamps = self._stamps[child]
        k = bisect.bisect_right(stamps, stamp_ns) - 1
        if k < 0:
            raise LookupError(f"no transform to {child!r} at or before {stamp_ns} ns (the "
                              f"first is at {stamps[0]} ns)")
        return self._poses[child][k]

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._parent:
            chain.append(self._parent[chain[-1]])
            if len(chain) > len(self._parent) + 1:
                raise ValueError(f"the frames above {frame!r} form a loop")
        return chain

    def _in_root(self, frame: str, chain: list[str], stamp_ns: int) -> Pose:
        pose = Pose(np.zeros(3))
        for child in chain[:-1]:
            pose = compose_poses(self._edge(child, stamp_ns), pose)
        return pose

    def pose(self, target: str, source: str, stamp_ns: int) -> Pose:
        """``source``'s pose in ``target`` at ``stamp_ns``: maps source coordinates into
        the target frame (tf2's lookupTransform(target, source, t)); LookupError when the
        two frames are not connected or a dynamic edge has no value yet."""
        up_s, up_t = self._chain(source), self._chain(target)
        if up_s[-1] != up_t[-1]:
            raise LookupError(f"frames {target!r} and {source!r} are not connected")
        root_s = self._in_root(source, up_s, stamp_ns)
        root_t = self._in_root(target, up_t, stamp_ns)
        return compose_poses(invert_pose(root_t), root_s)
