"""The frame tree's edges (the mount, the odometry) and lookups through it, as tf2 does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from creps_ros.perception.frame_tree import (
    BASE_LINK,
    LASER,
    ODOM,
    FrameTransform,
    FrameTree,
    invert_pose,
    mount_transform,
    odometry_transform,
)
from creps_ros.perception.frames import Pose, compose_poses, transform_points


def test_a_three_value_mount_is_base_link_to_laser_with_base_link_s_axes():
    mount = (0.14, 0.0, 0.16)     # the simulator's perception.laser_mount
    t = mount_transform(mount)
    assert (t.parent, t.child, t.stamp_ns) == (BASE_LINK, LASER, 0)
    np.testing.assert_array_equal(t.pose.position, mount)
    np.testing.assert_array_equal(t.pose.orientation, [0.0, 0.0, 0.0, 1.0])


def test_a_six_value_mount_is_position_and_roll_pitch_yaw():
    t = mount_transform([0.1, 0.0, 0.2, 0.0, 0.0, math.pi / 2], stamp_ns=5)
    assert t.stamp_ns == 5
    # the laser's x axis points along base_link's y
    np.testing.assert_allclose(transform_points([[1.0, 0.0, 0.0]], t.pose),
                               [[0.1, 1.0, 0.2]], atol=1e-12)


@pytest.mark.parametrize("mount", [[0.1, 0.2], [0.0] * 5, [0.0, 0.0, math.nan],
                                   [0.0, 0.0, 0.0, math.inf, 0.0, 0.0]])
def test_a_mount_of_another_length_or_not_finite_is_refused(mount):
    with pytest.raises(ValueError):
        mount_transform(mount)


def test_the_odometry_edge_keeps_the_values_it_is_given():
    q = (0.0, math.sin(0.05), 0.0, math.cos(0.05))
    t = odometry_transform((1.0, 2.0, 0.09), q, 1_500_000_000)
    assert (t.parent, t.child, t.stamp_ns) == (ODOM, BASE_LINK, 1_500_000_000)
    assert tuple(t.pose.orientation) == q and tuple(t.pose.position) == (1.0, 2.0, 0.09)
    with pytest.raises(ValueError):
        odometry_transform((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 0)


def test_invert_pose_undoes_the_pose():
    pose = Pose.from_xyz_rpy(0.3, -0.2, 0.5, 0.1, -0.4, 2.0)
    both = compose_poses(pose, invert_pose(pose))
    np.testing.assert_allclose(both.position, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(both.orientation), [0, 0, 0, 1], atol=1e-12)


def tree() -> FrameTree:
    ft = FrameTree()
    ft.add(mount_transform([0.14, 0.0, 0.16]), static=True)
    for k in range(3):        # the robot 1 m further and yawed 90 deg more each second
        yaw = k * math.pi / 2
        ft.add(odometry_transform((float(k), 0.0, 0.1), (0.0, 0.0, math.sin(yaw / 2),
                                                          math.cos(yaw / 2)), k * 10**9))
    return ft


def test_a_laser_point_lands_in_odom_through_the_latest_odometry_at_or_before_its_stamp():
    ft = tree()
    assert ft.frames == {ODOM, BASE_LINK, LASER}
    point = [[1.0, 0.0, 0.0]]          # 1 m ahead of the laser
    at_1 = ft.pose(ODOM, LASER, 1_500_000_000)     # odometry of t = 1 s: yaw 90 deg
    np.testing.assert_allclose(transform_points(point, at_1), [[1.0, 1.14, 0.26]], atol=1e-12)
    at_2 = ft.pose(ODOM, LASER, 2 * 10**9)
    np.testing.assert_allclose(transform_points(point, at_2), [[0.86, 0.0, 0.26]], atol=1e-12)
    # and back: odom in the laser frame is the inverse
    back = ft.pose(LASER, ODOM, 2 * 10**9)
    np.testing.assert_allclose(transform_points(transform_points(point, at_2), back), point,
                               atol=1e-12)


def test_a_lookup_before_the_first_odometry_or_between_unconnected_frames_fails():
    ft = tree()
    with pytest.raises(LookupError):
        ft.pose(ODOM, LASER, -1)
    ft.add(FrameTransform("map", "elsewhere", Pose(np.zeros(3))), static=True)
    with pytest.raises(LookupError):
        ft.pose(ODOM, "elsewhere", 0)
    with pytest.raises(ValueError):       # a frame has one parent
        ft.add(FrameTransform("map", BASE_LINK, Pose(np.zeros(3))))
