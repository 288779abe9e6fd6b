"""Control-path latency across processes: IMU message in -> flipper command out.

    python -m creps_ros.bench.control_latency [--messages 2000] [--rate 200]

Starts a real flipper_controller process on an isolated ROS domain, activates a
certified policy, feeds odometry and a point cloud so the policy (not the safe
pose) runs, then publishes IMU messages at ``--rate`` Hz. Each IMU message carries
a unique pitch; the controller's ``~/state`` echoes the pitch it acted on, which
identifies the command it produced. Prints median, p90, p99 and max latency, and
for reference the same figures for a bare DDS echo (a relay node that only
republishes) so the controller's own cost can be read off.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ECHO = r"""
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray
rclpy.init()
n = rclpy.create_node("echo")
pub = n.create_publisher(Float64MultiArray, "flipper_controller/state", 10)
def cb(m):
    s = 2.0 * (m.orientation.w * m.orientation.y)
    pub.publish(Float64MultiArray(data=[__import__("math").asin(max(-1, min(1, s)))]))
n.create_subscription(Imu, "imu", cb, qos_profile_sensor_data)
ex = SingleThreadedExecutor(); ex.add_node(n)
try:
    ex.spin()
except BaseException:
    pass
"""


def measure(kind: str, n_messages: int, rate: float, domain: int) -> np.ndarray:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu, PointCloud2
    from std_msgs.msg import Float64MultiArray, Header, String

    from creps_ros.nodes.conversions import points_to_cloud
    from creps_ros.safety.certificate import generate_key_file, issue, load_key

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="creps_latency_"))
    key_path = generate_key_file(tmp / "gate.key")
    if kind == "controller":
        cmd = [sys.executable, "-m", "creps_ros.nodes.flipper_controller", "--ros-args",
               "-p", f"key_file:={key_path}", "-p", "imu_timeout:=1.0",
               "-p", "odom_timeout:=1e1", "-p", "points_timeout:=30.0"]
    else:
        cmd = [sys.executable, "-c", ECHO]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("latency_driver", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    from rclpy.qos import qos_profile_sensor_data
    imu_pub = node.create_publisher(Imu, "imu", qos_profile_sensor_data)
    odom_pub = node.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    cloud_pub = node.create_publisher(PointCloud2, "points", qos_profile_sensor_data)
    cert_pub = node.create_publisher(String, "certified_policy", 10)
    received: dict[int, float] = {}

    def on_state(msg):
        t = time.perf_counter()
        if math.isfinite(msg.data[0]):  # NaN pitch: watchdog output before any IMU
            received.setdefault(round(msg.data[0] * 1e5), t)

    node.create_subscription(Float64MultiArray, "flipper_controller/state", on_state, 100)

    def spin_for(seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            ex.spin_once(timeout_sec=0.001)

    try:
        deadline = time.monotonic() + 30
        while imu_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            spin_for(0.05)
        if kind == "controller":
            while cert_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                spin_for(0.05)
            odom = Odometry()
            odom.pose.pose.position.z = 0.092
            odom.pose.pose.orientation.w = 1.0
            xs, ys = np.meshgrid(np.linspace(0.2, 1.2, 60), np.linspace(-0.3, 0.3, 20))
            ground = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1) - [0.14, 0, 0.252]
            for _ in range(5):
                odom_pub.publish(odom)
                cloud_pub.publish(points_to_cloud(ground, Header(frame_id="laser")))
                spin_for(0.1)
            now = node.get_clock().now().nanoseconds * 1e-9
            cert_pub.publish(String(data=issue(load_key(key_path), [0.5, 0, 0, 0, 0, 0],
                                               candidate_id="bench", now=now,
                                               validity_s=60, model_id="bench")))
            spin_for(1.0)
        sent: dict[int, float] = {}
        period = 1.0 / rate
        t_next = time.perf_counter()
        for i in range(1, n_messages + 50):
            pitch = i * 1e-5
            msg = Imu()
            msg.orientation.y, msg.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
            if kind == "controller" and i % 20 == 0:
                odom_pub.publish(odom)
            while time.perf_counter() < t_next:
                ex.spin_once(timeout_sec=0)
            sent[i] = time.perf_counter()
            imu_pub.publish(msg)
            t_next += period
        spin_for(1.0)
    finally:
        proc.terminate()
        proc.wait(10)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    # the first 50 messages are warm-up
    lat = [received[k] - sent[k] for k in sent if k in received and k > 50]
    if len(lat) < 0.9 * (n_messages - 1):
        print(f"  warning: only {len(lat)} of {n_messages} messages matched")
    return np.array(lat) * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--rate", type=float, default=200.0)
    args = parser.parse_args(argv)
    print(f"IMU -> command latency across processes, {args.messages} messages at "
          f"{args.rate:g} Hz (Fast DDS, localhost)")
    print(f"{'path':>22} {'n':>6} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for i, kind in enumerate(("echo", "controller")):
        lat = measure(kind, args.messages, args.rate, domain=190 + i)
        label = "DDS echo (reference)" if kind == "echo" else "flipper_controller"
        print(f"{label:>22} {len(lat):>6} {np.median(lat):>10.3f} "
              f"{np.percentile(lat, 90):>8.3f} {np.percentile(lat, 99):>8.3f} "
              f"{lat.max():>8.3f}")


if __name__ == "__main__":
    main()
