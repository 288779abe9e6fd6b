"""PointCloud2 packing/unpacking and REP-103 angles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from creps_ros.common.rotations import pitch_of, yaw_of
from creps_ros.common.wire import InputError
from creps_ros.nodes.conversions import (
    cloud_to_points,
    odometry_xy_yaw,
    points_to_cloud,
)
from test.fuzz import FUZZ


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
    assert pitch_of(q) == pytest.approx(angle)
    nose = np.array([math.cos(angle), 0.0, -math.sin(angle)])  # rotated x axis
    assert (nose[2] < 0) == (angle > 0)


def test_yaw():
    q = (0.0, 0.0, math.sin(0.35), math.cos(0.35))
    assert yaw_of(q) == pytest.approx(0.7)


# ----------------------------------------------------------------------------- hostile input


def test_a_cloud_of_width_zero_is_no_points():
    msg = points_to_cloud(np.zeros((5, 3)), Header())
    msg.width = 0
    assert cloud_to_points(msg).shape == (0, 3)


@pytest.mark.parametrize("change", [
    {"point_step": 0}, {"point_step": 8}, {"row_step": 1, "height": 2, "width": 1},
    {"height": 3, "row_step": 7}, {"width": 2**31, "height": 2**31},
])
def test_inconsistent_layouts_raise_input_error(change):
    msg = points_to_cloud(np.zeros((6, 3)), Header())
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(InputError):
        cloud_to_points(msg)


_u32 = st.one_of(st.integers(0, 40), st.sampled_from([2**31, 2**32 - 1]))
_fields = st.lists(st.builds(
    PointField, name=st.sampled_from(["x", "y", "z", "intensity", ""]),
    offset=_u32, datatype=st.integers(0, 9), count=st.integers(0, 3)), max_size=6)


def _random_cloud(fields, width, height, point_step, row_step, bigendian, data):
    return PointCloud2(height=height, width=width, fields=fields, is_bigendian=bigendian,
                       point_step=point_step, row_step=row_step, data=data)


def _mutated_cloud(n, attr, value):
    """A valid cloud of ``n`` points with one attribute changed (valid-looking input)."""
    msg = points_to_cloud(np.arange(3 * n, dtype=float).reshape(n, 3), Header())
    setattr(msg, attr, value)
    return msg


_clouds = st.one_of(
    st.builds(_random_cloud, _fields, _u32, _u32, _u32, _u32, st.booleans(),
              st.binary(max_size=600)),
    st.builds(_mutated_cloud, st.integers(0, 20),
              st.sampled_from(["width", "height", "point_step", "row_step"]), _u32),
    st.builds(_mutated_cloud, st.integers(0, 20), st.just("fields"), _fields),
    st.builds(_mutated_cloud, st.integers(0, 20), st.just("data"), st.binary(max_size=300)),
)


@FUZZ
@given(_clouds)
def test_any_cloud_converts_to_points_or_raises_input_error(msg):
    try:
        pts = cloud_to_points(msg)
    except InputError:
        return
    assert pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 3
    assert pts.shape[0] == msg.width * msg.height


@FUZZ
@given(st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 3),
       st.one_of(st.tuples(*[st.floats(allow_nan=True, allow_infinity=True)] * 4),
                 st.floats(-3.0, 3.0).map(lambda a: (0.0, 0.0, math.sin(a), math.cos(a)))))
def test_odometry_converts_to_a_finite_planar_pose_or_raises_input_error(position, q):
    try:
        x, y, yaw = odometry_xy_yaw(position, q)
    except InputError:
        return
    assert all(math.isfinite(v) for v in (x, y, yaw)) and -math.pi <= yaw <= math.pi


def test_odometry_that_is_no_rotation_raises_input_error():
    assert odometry_xy_yaw((1.0, 2.0, 0.0), (0.0, 0.0, math.sin(0.35), math.cos(0.35))) \
        == pytest.approx((1.0, 2.0, 0.7))
    for pos, q in [((math.nan, 0, 0), (0, 0, 0, 1)), ((0, 0, 0), (1e200, 0, 0, 1)),
                   ((0, 0, 0), (0, 0, 0, 0))]:
        with pytest.raises(InputError):
            odometry_xy_yaw(pos, q)
