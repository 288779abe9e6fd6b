"""Control-path latency across processes: IMU message in -> flipper command out.

    python -m creps_ros.bench.control_latency [--messages 2000] [--rate 200]
        [--scan-rate 0] [--busy-wait]

Starts a real flipper_controller process and, for reference, a bare DDS echo (a
Python relay node that only turns the IMU orientation into a command on the same
topic) on an isolated ROS domain, each in its own namespace. The controller gets a
certified policy whose front command is 0.5 * pitch (omega = [0.5, 0, 0, 0, 0, 0]),
odometry and a point cloud, so the policy (not the safe pose) runs. Then both get
IMU messages at ``--rate`` Hz, interleaved half a period apart, so that the two
paths see the same machine load (on a shared machine the load drifts; measuring
the two one after the other mixes that drift into the comparison). Each IMU
message carries a unique pitch, so the front angle of each
``flipper_position_controller/commands`` message identifies the IMU message it
came from: the time measured is IMU published -> command received, on the
command topic itself. Prints median, p90, p99 and max per path, with the load
average before and after.

``--scan-rate`` also sends the controller a 1200-point scan at that rate during
the measurement (each scan is an octomap insert on the controller's main thread).
The driver blocks in its executor between messages; ``--busy-wait`` polls instead
(``spin_once(0)``, how the first README figures were measured: on a two-core
machine the poll takes a core from the nodes measured, and each poll costs
~0.2-0.4 ms of executor overhead before an arrival is noticed).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ECHO = r"""
import math
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64MultiArray
rclpy.init()
n = rclpy.create_node("echo")
pub = n.create_publisher(Float64MultiArray, "flipper_position_controller/commands", 10)
def cb(m):
    s = 2.0 * (m.orientation.w * m.orientation.y)
    front = 0.5 * math.asin(max(-1.0, min(1.0, s)))
    pub.publish(Float64MultiArray(data=[front, front, 0.0, 0.0]))
n.create_subscription(Imu, "imu", cb, qos_profile_sensor_data)
ex = SingleThreadedExecutor(); ex.add_node(n)
try:
    ex.spin()
except BaseException:
    pass
"""

#: the bench policy: front angle = 0.5 * pitch, everything else 0
OMEGA = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]


@dataclass(frozen=True)
class PathSpec:
    """One process under test: ``argv`` is completed with ``--ros-args -r __ns:=/<ns>``."""

    label: str
    namespace: str
    argv: tuple[str, ...]
    controller: bool   # gets the policy, odometry and scans


def controller_path(module: str = "creps_ros.nodes.flipper_controller",
                    label: str = "flipper_controller", namespace: str = "controller") -> PathSpec:
    return PathSpec(label, namespace, (sys.executable, "-m", module), True)


def echo_path() -> PathSpec:
    return PathSpec("DDS echo (reference)", "echo", (sys.executable, "-c", ECHO), False)


def ground_scan(n_points: int = 1200) -> np.ndarray:
    """~``n_points`` points on flat ground ahead of a base at the origin, in the laser
    frame (a 3:1 grid over 1.0 x 0.6 m)."""
    ny = max(2, round(math.sqrt(n_points / 3.0)))
    nx = max(2, round(n_points / ny))
    xs, ys = np.meshgrid(np.linspace(0.2, 1.2, nx), np.linspace(-0.3, 0.3, ny))
    return np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1) - [0.14, 0, 0.252]


def measure(paths: list[PathSpec], n_messages: int, rate: float, domain: int,
            scan_rate: float = 0.0, busy_wait: bool = False,
            scan_points: int = 1200) -> dict[str, np.ndarray]:
    """Latencies [ms] per path label (the first 50 messages are warm-up)."""
    import rclpy
    from creps_ros_interfaces.msg import Certificate as CertificateMsg
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, PointCloud2
    from std_msgs.msg import Float64MultiArray, Header

    from creps_ros.nodes.conversions import points_to_cloud
    from creps_ros.nodes.safety_messages import certificate_to_msg
    from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="creps_latency_"))
    key_path = generate_key_file(tmp / "gate.key")
    procs = []
    for p in paths:
        argv = [*p.argv, "--ros-args", "-r", f"__ns:=/{p.namespace}"]
        if p.controller:
            argv += ["-p", f"key_file:={key_path}", "-p", "imu_timeout:=1.0",
                     "-p", "odom_timeout:=1e1", "-p", "points_timeout:=30.0"]
        procs.append(subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("latency_driver", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    received: dict[str, dict[int, float]] = {p.label: {} for p in paths}
    imu_pubs, odom_pubs, cloud_pubs, cert_pubs = [], [], [], []
    for p in paths:
        ns = "/" + p.namespace
        imu_pubs.append(node.create_publisher(Imu, f"{ns}/imu", qos_profile_sensor_data))
        if p.controller:
            odom_pubs.append(node.create_publisher(Odometry, f"{ns}/odom",
                                                   qos_profile_sensor_data))
            cloud_pubs.append(node.create_publisher(PointCloud2, f"{ns}/points",
                                                    qos_profile_sensor_data))
            cert_pubs.append(node.create_publisher(CertificateMsg, f"{ns}/certified_policy", 10))

        def on_command(msg, into=received[p.label]):
            t = time.perf_counter()
            # front = 0.5 * pitch, pitch = i * 1e-5; the safe pose (0) maps to key 0, which
            # is never sent, and watchdog repeats of a command keep its first arrival time
            into.setdefault(round(msg.data[0] / OMEGA[0] * 1e5), t)

        node.create_subscription(Float64MultiArray, f"{ns}/flipper_position_controller/commands",
                                 on_command, 100)

    def spin_for(seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            ex.spin_once(timeout_sec=0.001)

    sent: dict[int, list[float]] = {}
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(
                pub.get_subscription_count() for pub in imu_pubs + cert_pubs):
            spin_for(0.05)
        odom = Odometry()
        odom.pose.pose.position.z = 0.092
        odom.pose.pose.orientation.w = 1.0
        scan = points_to_cloud(ground_scan(scan_points), Header(frame_id="laser"))
        for _ in range(5):
            for pub in odom_pubs:
                pub.publish(odom)
            for pub in cloud_pubs:
                pub.publish(scan)
            spin_for(0.1)
        now = node.get_clock().now().nanoseconds * 1e-9
        for k, pub in enumerate(cert_pubs):
            pub.publish(certificate_to_msg(issue_certificate(
                load_key(key_path), OMEGA, candidate_id=f"bench{k}", now=now, validity_s=60,
                model_id="bench")))
        spin_for(1.0)
        # the schedule: path k gets IMU message i at t0 + i * period + k * slot; odometry
        # (rate / 20) and scans (scan_rate) go to the controllers at random times, as
        # unsynchronised sensors do (a fixed phase would always, or never, collide)
        period = 1.0 / rate
        slot = period / len(paths)
        rng = np.random.default_rng(0)
        t0 = time.perf_counter() + 0.01
        events = [(t0 + i * period + k * slot, "imu", i, k)
                  for i in range(1, n_messages + 50) for k in range(len(paths))]
        t_end = events[-1][0]
        for what, every in (("odom", 20 * period), ("scan", scan_rate and 1.0 / scan_rate)):
            if every:
                ts = np.arange(t0, t_end, every)
                events += [(float(t), what, 0, 0)
                           for t in ts + rng.uniform(0, period, ts.size)]
        events.sort()
        msg = Imu()
        for t, what, i, k in events:
            while (wait := t - time.perf_counter()) > 0:
                ex.spin_once(timeout_sec=0 if busy_wait else wait)
            if what == "imu":
                pitch = i * 1e-5
                msg.orientation.y, msg.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
                sent.setdefault(i, []).append(time.perf_counter())
                imu_pubs[k].publish(msg)
            else:
                for pub in odom_pubs if what == "odom" else cloud_pubs:
                    pub.publish(odom if what == "odom" else scan)
        spin_for(1.0)
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    out = {}
    for k, p in enumerate(paths):
        got = received[p.label]
        lat = [got[i] - times[k] for i, times in sent.items() if i in got and i > 50]
        if len(lat) < 0.9 * (n_messages - 1):
            print(f"  warning: {p.label}: only {len(lat)} of {n_messages} messages matched")
        out[p.label] = np.array(lat) * 1e3
    return out


def print_row(label: str, lat: np.ndarray, note: str = "") -> None:
    if len(lat) == 0:
        print(f"{label:>22} {0:>6}  no command matched an IMU message  {note}")
        return
    print(f"{label:>22} {len(lat):>6} {np.median(lat):>10.3f} {np.percentile(lat, 90):>8.3f} "
          f"{np.percentile(lat, 99):>8.3f} {lat.max():>8.3f}  {note}", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--scan-rate", type=float, default=0.0,
                        help="also send the controller a scan at this rate [Hz]")
    parser.add_argument("--scan-points", type=int, default=1200,
                        help="points per scan (the rover's laser: ~10000)")
    parser.add_argument("--busy-wait", action="store_true",
                        help="the driver polls (spin_once(0)) between messages instead of "
                             "blocking (how the first README figures were measured)")
    args = parser.parse_args(argv)
    print(f"IMU -> flipper command latency across processes, {args.messages} messages at "
          f"{args.rate:g} Hz per path, interleaved (Fast DDS, localhost)"
          + (f"; scans of {args.scan_points} points at {args.scan_rate:g} Hz to the controller"
             if args.scan_rate else ""))
    print(f"{'path':>22} {'n':>6} {'median ms':>10} {'p90 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    load0 = os.getloadavg()
    res = measure([echo_path(), controller_path()], args.messages, args.rate, domain=190,
                  scan_rate=args.scan_rate, busy_wait=args.busy_wait,
                  scan_points=args.scan_points)
    load1 = os.getloadavg()
    for label, lat in res.items():
        print_row(label, lat)
    print(f"load average (1/5/15 min) before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
          f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")


if __name__ == "__main__":
    main()
