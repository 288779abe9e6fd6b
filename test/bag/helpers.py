"""Shared pieces of the bag tests: sample messages, a bag writer, running the CLIs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Header, String

from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from creps_ros.nodes.conversions import points_to_cloud
from test.nodes.harness import REPO, node_env

T0 = 1_700_000_000_000_000_000


def imu(i: int) -> Imu:
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = 1000 + i // 200, (i % 200) * 5_000_000
    m.header.frame_id = f"imu_{i}"
    m.orientation.x, m.orientation.y = 1e-3 * i, -2e-3 * i
    m.orientation.z, m.orientation.w = 0.25, float(np.sqrt(max(0.0, 1 - 0.0625)))
    m.angular_velocity.z = 0.1 * i
    m.linear_acceleration.z = 9.81 + 1e-4 * i
    m.orientation_covariance = [float(i + k) for k in range(9)]
    m.linear_acceleration_covariance = [0.5 * k for k in range(9)]
    return m


def cloud(i: int, n: int = 1000) -> PointCloud2:
    pts = np.random.default_rng(i).uniform(-5, 5, size=(n, 3))
    header = Header(frame_id="laser")
    header.stamp.sec = 2000 + i
    return points_to_cloud(pts, header)


def chatter(text: str = "hello from the publisher \u2713") -> String:
    return String(data=text)


def equal_fields(ros_msg, other, path: str = "msg") -> None:
    """Assert an rclpy message and a rosbags (or other attribute-style) message agree in
    every field, recursively."""
    for name in ros_msg.get_fields_and_field_types():
        a, b = getattr(ros_msg, name), getattr(other, name)
        where = f"{path}.{name}"
        if hasattr(a, "get_fields_and_field_types"):
            equal_fields(a, b, where)
        elif isinstance(a, str | bool | int | float):
            assert a == b, f"{where}: {a!r} != {b!r}"
        elif isinstance(a, bytes):
            assert bytes(a) == bytes(b), where
        else:
            seq_a, seq_b = list(a), list(b)
            assert len(seq_a) == len(seq_b), f"{where}: length {len(seq_a)} != {len(seq_b)}"
            if seq_a and hasattr(seq_a[0], "get_fields_and_field_types"):
                for k, (x, y) in enumerate(zip(seq_a, seq_b, strict=True)):
                    equal_fields(x, y, f"{where}[{k}]")
            else:
                assert np.array_equal(np.asarray(seq_a), np.asarray(seq_b)), where


def write_sample_bag(path: Path, n_imu: int = 400, n_cloud: int = 5, **kw) -> BagWriter:
    """IMU at 200 Hz, a cloud every n_imu/n_cloud IMU messages, one latched String."""
    bag = BagWriter(path, **kw)
    h_imu = bag.add_topic("/imu", "sensor_msgs/msg/Imu", [make_profile()])
    h_pts = bag.add_topic("/points", "sensor_msgs/msg/PointCloud2", [make_profile(depth=5)])
    h_str = bag.add_topic("/chatter", "std_msgs/msg/String",
                          [make_profile(depth=1, durability=1)])
    bag.write(h_str, serialize_message(chatter()), T0)
    every = max(1, n_imu // max(1, n_cloud))
    for i in range(n_imu):
        t = T0 + 1 + i * 5_000_000
        bag.write(h_imu, serialize_message(imu(i)), t)
        if i % every == 0 and i // every < n_cloud:
            bag.write(h_pts, serialize_message(cloud(i // every)), t + 1)
    return bag


def run_cli(module: str, *args: str, domain: int | None = None,
            timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = node_env(domain) if domain is not None else None
    return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def start(module: str, args: list[str], domain: int, log: Path) -> subprocess.Popen:
    fh = open(log, "w")  # the child owns it; closed at exit
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], cwd=REPO,
                            env=node_env(domain), stdout=fh, stderr=subprocess.STDOUT)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The process failed cleanly: nonzero, no traceback, one error line on stderr."""
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1, proc.stderr
    return lines[0]
