"""Message <-> numpy conversions shared by the nodes (sensor_msgs_py is not on pip).

Transforms: :func:`transform_stamped` and :func:`tf_message` turn the frame tree's edges
(:class:`creps_ros.perception.frame_tree.FrameTransform`) into what ``/tf`` and
``/tf_static`` carry (tf2_msgs/TFMessage); :func:`frame_transform` reads one back.

PointCloud2 packing follows sensor_msgs/PointField conventions: x, y, z as FLOAT32
at offsets 0, 4, 8 in little-endian points; unpacking accepts any layout that
has float32 x/y/z fields (extra fields, padding, big-endian).

Messages come from anyone on the domain: :func:`cloud_to_points` and
:func:`odometry_xy_yaw` return a valid value or raise
:class:`creps_ros.common.wire.InputError`, never anything else.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from creps_ros.common.rotations import yaw_of
from creps_ros.common.stamps import ns_of
from creps_ros.common.wire import InputError, finite_vector, unit_quaternion
from creps_ros.nodes.fields import time_msg_ns
from creps_ros.perception.frame_tree import FrameTransform
from creps_ros.perception.frames import Pose

_DTYPES = {
    PointField.INT8: "i1", PointField.UINT8: "u1", PointField.INT16: "i2",
    PointField.UINT16: "u2", PointField.INT32: "i4", PointField.UINT32: "u4",
    PointField.FLOAT32: "f4", PointField.FLOAT64: "f8",
}


def points_to_cloud(points: np.ndarray, header: Header) -> PointCloud2:
    """(N, 3) float array -> dense little-endian PointCloud2 with x, y, z float32."""
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = pts.shape[0]
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate("xyz")]
    msg.is_bigendian = False
    msg.point_step = 12
    msg.row_step = 12 * pts.shape[0]
    msg.is_dense = bool(np.all(np.isfinite(pts)))
    msg.data = pts.tobytes()
    return msg


def cloud_to_points(msg: PointCloud2) -> np.ndarray:
    """PointCloud2 -> (N, 3) float64 array (N may be 0; points may be non-finite);
    :class:`~creps_ros.common.wire.InputError` for a cloud whose layout does not hold up."""
    names = {f.name: f for f in msg.fields}
    if not all(n in names for n in "xyz"):
        raise InputError(f"point cloud lacks x/y/z fields (has {sorted(names)[:8]})")
    width, height, step = int(msg.width), int(msg.height), int(msg.point_step)
    n_points = width * height
    if n_points == 0:
        return np.zeros((0, 3))
    n_bytes = len(msg.data)
    if step <= 0 or n_bytes < n_points * step:
        raise InputError(f"point cloud data has {n_bytes} bytes, expected "
                         f"{n_points} x {step}")
    endian = ">" if msg.is_bigendian else "<"
    formats, offsets = [], []
    for n in "xyz":
        f = names[n]
        if f.datatype not in _DTYPES:
            raise InputError(f"unsupported PointField datatype {f.datatype} for {n}")
        size = np.dtype(_DTYPES[f.datatype]).itemsize
        if not 0 <= int(f.offset) <= step - size:
            raise InputError(f"field {n} at offset {f.offset} does not fit a {step}-byte point")
        formats.append(endian + _DTYPES[f.datatype])
        offsets.append(int(f.offset))
    # row_step may pad rows; take each row's first width*point_step bytes
    row_step = int(msg.row_step)
    padded = height > 1 and row_step != width * step
    if padded and (row_step < width * step or n_bytes < height * row_step):
        raise InputError(f"point cloud rows of {row_step} bytes do not hold {width} points "
                         f"of {step} bytes in {n_bytes} bytes")
    try:
        dtype = np.dtype({"names": list("xyz"), "formats": formats, "offsets": offsets,
                          "itemsize": step})
        raw = np.frombuffer(msg.data, dtype=np.uint8, count=n_bytes)
        if padded:
            raw = raw[: height * row_step].reshape(height, row_step)[:, : width * step]
            raw = np.ascontiguousarray(raw).reshape(-1)
        rec = raw[: n_points * step].view(dtype)
    except (ValueError, TypeError) as exc:  # e.g. overlapping fields
        raise InputError(f"point cloud layout not readable: {exc}") from exc
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(float)


def nonfinite_points(points: np.ndarray) -> int:
    """How many points of an (N, 3) array have a non-finite coordinate (a laser beam
    without a return in a non-dense cloud)."""
    return int(np.count_nonzero(~np.isfinite(points).all(axis=1))) if len(points) else 0


def odometry_xy_yaw(position: tuple[float, float, float],
                    quaternion_xyzw: tuple[float, float, float, float]
                    ) -> tuple[float, float, float]:
    """A planar pose (x, y, yaw) from an odometry pose; :class:`~creps_ros.common.wire.InputError`
    for a non-finite position or a quaternion that is not a rotation."""
    x, y, _ = finite_vector(position, 3, "odometry position")
    return x, y, yaw_of(unit_quaternion(quaternion_xyzw, "odometry orientation"))


def transform_stamped(transform: FrameTransform) -> TransformStamped:
    """One frame-tree edge as geometry_msgs/TransformStamped (header: the parent frame and
    the edge's stamp; child_frame_id: the child)."""
    msg = TransformStamped(header=Header(stamp=time_msg_ns(int(transform.stamp_ns)),
                                         frame_id=transform.parent),
                           child_frame_id=transform.child)
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in transform.pose[0])
    r.x, r.y, r.z, r.w = (float(v) for v in transform.pose[1])
    return msg


def tf_message(transforms: Iterable[FrameTransform]) -> TFMessage:
    """The edges as one tf2_msgs/TFMessage (what /tf and /tf_static carry)."""
    return TFMessage(transforms=[transform_stamped(t) for t in transforms])


def frame_transform(msg) -> FrameTransform:
    """A geometry_msgs/TransformStamped (an rclpy message or one decoded from a bag) back as
    a frame-tree edge; InputError for a non-finite translation or a quaternion that is not
    a rotation."""
    t, r = msg.transform.translation, msg.transform.rotation
    position = finite_vector((t.x, t.y, t.z), 3, "transform translation")
    rotation = unit_quaternion((r.x, r.y, r.z, r.w), "transform rotation")
    return FrameTransform(str(msg.header.frame_id), str(msg.child_frame_id),
                          Pose(np.asarray(position, float), np.asarray(rotation, float)),
                          ns_of(msg.header.stamp))
