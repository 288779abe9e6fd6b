"""Message <-> numpy conversions shared by the nodes (sensor_msgs_py is not on pip).

PointCloud2 packing follows sensor_msgs/PointField conventions: x, y, z as FLOAT32
at offsets 0, 4, 8 in little-endian points; unpacking accepts any layout that
has float32 x/y/z fields (extra fields, padding, big-endian).
"""

from __future__ import annotations

import math

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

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
    """PointCloud2 -> (N, 3) float64 array; raises ValueError on malformed clouds."""
    names = {f.name: f for f in msg.fields}
    if not all(n in names for n in "xyz"):
        raise ValueError(f"point cloud lacks x/y/z fields (has {sorted(names)})")
    n_points = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    if n_points == 0:
        return np.zeros((0, 3))
    if step <= 0 or len(msg.data) < n_points * step:
        raise ValueError(f"point cloud data has {len(msg.data)} bytes, expected "
                         f"{n_points} x {step}")
    endian = ">" if msg.is_bigendian else "<"
    formats, offsets, fnames = [], [], []
    for n in "xyz":
        f = names[n]
        if f.datatype not in _DTYPES:
            raise ValueError(f"unsupported PointField datatype {f.datatype} for {n}")
        formats.append(endian + _DTYPES[f.datatype])
        offsets.append(int(f.offset))
        fnames.append(n)
    dtype = np.dtype({"names": fnames, "formats": formats, "offsets": offsets,
                      "itemsize": step})
    # row_step may pad rows; take each row's first width*point_step bytes
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.height > 1 and msg.row_step != msg.width * step:
        raw = raw.reshape(msg.height, msg.row_step)[:, : msg.width * step].reshape(-1)
    rec = raw[: n_points * step].view(dtype)
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(float)


def pitch_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """REP-103 pitch (rotation about body y, positive nose down) from a unit quaternion."""
    s = 2.0 * (w * y - z * x)
    return math.asin(max(-1.0, min(1.0, s)))


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
