"""PointCloud2 packing/unpacking and REP-103 angles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from creps_ros.nodes.conversions import (
    cloud_to_points,
    pitch_from_quaternion,
    points_to_cloud,
    yaw_from_quaternion,
)


def test_round_trip_preserves_float32_points():
    pts = np.random.default_rng(0).normal(size=(1000, 3))
    out = cloud_to_points(points_to_cloud(pts, Header(frame_id="laser")))
    np.testing.assert_array_equal(out, pts.astype(np.float32).astype(float))


def test_foreign_layout_with_padding_and_intensity_is_read():
    pts = np.arange(12, dtype=np.float64).reshape(4, 3)
    rec = np.zeros(4, dtype=[("x", ">f8"), ("pad", "u1", 4), ("y", ">f8"), ("z", ">f8"),
                             ("intensity", ">f4")])
    rec["x"], rec["y"], rec["z"] = pts.T
    msg = PointCloud2(height=1, width=4, is_bigendian=True, point_step=rec.itemsize,
                      row_step=rec.itemsize * 4, data=rec.tobytes())
    off = {n: rec.dtype.fields[n][1] for n in "xyz"}
    msg.fields = [PointField(name=n, offset=off[n], datatype=PointField.FLOAT64, count=1)
                  for n in "xyz"]
    np.testing.assert_array_equal(cloud_to_points(msg), pts)


def test_truncated_or_fieldless_clouds_raise():
    msg = points_to_cloud(np.zeros((10, 3)), Header())
    msg.data = msg.data[:50]
    with pytest.raises(ValueError, match="bytes"):
        cloud_to_points(msg)
    msg2 = points_to_cloud(np.zeros((2, 3)), Header())
    msg2.fields = msg2.fields[:2]
    with pytest.raises(ValueError, match="x/y/z"):
        cloud_to_points(msg2)


@pytest.mark.parametrize("angle", [-0.5, 0.0, 0.3, 1.2])
def test_pitch_follows_rep103_nose_down_positive(angle):
    # rotation by +angle about +y: the x axis (nose) tips towards -z (down)
    q = (0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2))
    assert pitch_from_quaternion(*q) == pytest.approx(angle)
    nose = np.array([math.cos(angle), 0.0, -math.sin(angle)])  # rotated x axis
    assert (nose[2] < 0) == (angle > 0)


def test_yaw():
    q = (0.0, 0.0, math.sin(0.35), math.cos(0.35))
    assert yaw_from_quaternion(*q) == pytest.approx(0.7)
