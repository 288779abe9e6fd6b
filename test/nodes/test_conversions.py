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


def test_frame_transforms_go_into_tf_messages_and_come_back_exactly():
    """What sim_rover puts on /tf and /tf_static: each edge one TransformStamped, the
    parent in header.frame_id, the stamp to the nanosecond, the values as float64."""
    from rclpy.serialization import deserialize_message, serialize_message
    from tf2_msgs.msg import TFMessage

    from creps_ros.common.stamps import ns_of
    from creps_ros.nodes.conversions import frame_transform, tf_message
    from creps_ros.perception.frame_tree import mount_transform, odometry_transform

    q = (0.01, -0.2, 0.03, math.sqrt(1 - 0.01**2 - 0.2**2 - 0.03**2))
    edges = [odometry_transform((1.25, -0.5, 0.092), q, 12_345_678_901),
             mount_transform([0.14, 0.0, 0.16], stamp_ns=7)]
    msg = deserialize_message(serialize_message(tf_message(edges)), TFMessage)
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        ("odom", "base_link"), ("base_link", "laser")]
    first = msg.transforms[0]
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (12, 345_678_901)
    assert ns_of(first.header.stamp) == 12_345_678_901
    r = first.transform.rotation
    assert (r.x, r.y, r.z, r.w) == q
    back = [frame_transform(t) for t in msg.transforms]
    for edge, got in zip(edges, back, strict=True):
        assert (got.parent, got.child, got.stamp_ns) == (edge.parent, edge.child,
                                                         edge.stamp_ns)
        np.testing.assert_array_equal(got.pose.position, edge.pose.position)
        np.testing.assert_allclose(got.pose.orientation, edge.pose.orientation, rtol=0,
                                   atol=1e-15)


def test_a_transform_that_is_no_rotation_is_refused():
    from geometry_msgs.msg import TransformStamped

    from creps_ros.nodes.conversions import frame_transform

    bad = TransformStamped()
    bad.transform.rotation.w = 0.0
    with pytest.raises(InputError):
        frame_transform(bad)
    bad.transform.rotation.w = 1.0
    bad.transform.translation.x = math.nan
    with pytest.raises(InputError):
        frame_transform(bad)
