"""Recording throughput of the real bag_record node: IMU + point clouds for ~10 s.

    python -m creps_ros.bench.recording [--duration 10] [--imu-rate 200] [--cloud-rate 20]
        [--points 10000] [--compression zstd] [--reliable] [--keep DIR]

Starts ``bag_record`` as its own process on an isolated ROS domain, publishes IMU messages
and PointCloud2 clouds (x, y, z float32, random points, so compression cannot cheat) from
this process at the given rates with the rover's sensor-data QoS (best effort; ``--reliable``
for reliable), stops the recorder with SIGINT and reads the bag back. Prints, per topic,
published vs recorded counts (drops), and the recorder's throughput: messages/s, payload
MB/s, bag size and the recorder process's CPU time.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m creps_ros.bench.recording",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of publishing")
    ap.add_argument("--imu-rate", type=float, default=200.0)
    ap.add_argument("--cloud-rate", type=float, default=20.0)
    ap.add_argument("--points", type=int, default=10000, help="points per cloud")
    ap.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    ap.add_argument("--reliable", action="store_true", help="reliable QoS instead of "
                    "sensor-data (best effort)")
    ap.add_argument("--keep", type=Path, help="write the bag here and keep it")
    ap.add_argument("--domain", type=int, default=190 + os.getpid() % 40)
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Imu, PointCloud2
    from std_msgs.msg import Header

    from creps_ros.bag.reader import BagReader
    from creps_ros.nodes.conversions import points_to_cloud

    tmp = Path(tempfile.mkdtemp(prefix="creps_bagbench_"))
    bag_dir = args.keep if args.keep is not None else tmp / "bench"
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    log_path = tmp / "bag_record.log"
    log = open(log_path, "w")  # closed below
    rec = subprocess.Popen(
        [sys.executable, "-m", "creps_ros.nodes.bag_record", "-o", str(bag_dir), "/imu",
         "/points", "--compression", args.compression, "--ros-args", "-p",
         "status_period:=0.0"], env=env, stdout=log, stderr=subprocess.STDOUT)

    rclpy.init(domain_id=args.domain)
    node = rclpy.create_node("bag_bench_publisher")
    qos = (QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE) if args.reliable
           else qos_profile_sensor_data)
    pub_imu = node.create_publisher(Imu, "/imu", qos)
    pub_pts = node.create_publisher(PointCloud2, "/points", qos)
    rng = np.random.default_rng(0)
    clouds = [points_to_cloud(rng.uniform(-10, 10, (args.points, 3)), Header(frame_id="laser"))
              for _ in range(16)]
    imu = Imu()
    imu.header.frame_id = "imu_link"
    imu.orientation.w = 1.0
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and (pub_imu.get_subscription_count() == 0
                                          or pub_pts.get_subscription_count() == 0):
            if rec.poll() is not None:
                raise RuntimeError(f"bag_record exited: {log_path.read_text()}")
            time.sleep(0.05)
        if pub_imu.get_subscription_count() == 0:
            raise RuntimeError("bag_record never subscribed")
        time.sleep(1.0)
        n_imu = n_pts = 0
        cloud_bytes = len(clouds[0].data)
        t0 = time.monotonic()
        next_imu = next_pts = t0
        d_imu, d_pts = 1.0 / args.imu_rate, 1.0 / args.cloud_rate
        while True:
            now = time.monotonic()
            if now - t0 >= args.duration:
                break
            if now >= next_imu:
                imu.header.stamp = node.get_clock().now().to_msg()
                imu.angular_velocity.z = float(n_imu)
                pub_imu.publish(imu)
                n_imu += 1
                next_imu += d_imu
            if now >= next_pts:
                c = clouds[n_pts % len(clouds)]
                c.header.stamp = node.get_clock().now().to_msg()
                pub_pts.publish(c)
                n_pts += 1
                next_pts += d_pts
            time.sleep(max(0.0, min(next_imu, next_pts) - time.monotonic()))
        elapsed = time.monotonic() - t0
        time.sleep(1.0)                 # let the recorder drain its queues
    finally:
        if rec.poll() is None:
            rec.send_signal(signal.SIGINT)
        try:
            rec.wait(60)
        except subprocess.TimeoutExpired:
            rec.kill()
            rec.wait()
        log.close()
        node.destroy_node()
        rclpy.try_shutdown()
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
    if rec.returncode != 0:
        print(log_path.read_text(), file=sys.stderr)
        return 1

    t_read = time.monotonic()
    bag = BagReader(bag_dir)
    counts: dict[str, int] = {}
    payload = 0
    for m in bag.messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
        payload += len(m.data)
    t_read = time.monotonic() - t_read
    size = sum(f.stat().st_size for f in bag.files)
    total = sum(counts.values())
    print(f"bag_record benchmark: {args.duration:.0f} s of IMU at {args.imu_rate:.0f} Hz + "
          f"{args.points}-point clouds ({cloud_bytes / 1e3:.0f} kB) at {args.cloud_rate:.0f} "
          f"Hz, {'reliable' if args.reliable else 'sensor-data (best effort)'} QoS, "
          f"{args.compression} chunks")
    print(f"{'topic':<10}{'published':>10}{'recorded':>10}{'dropped':>9}")
    for topic, sent in (("/imu", n_imu), ("/points", n_pts)):
        got = counts.get(topic, 0)
        print(f"{topic:<10}{sent:>10}{got:>10}{sent - got:>9}  ({100 * (sent - got) / sent:.2f} %)")
    print(f"throughput: {total / elapsed:.0f} messages/s, {payload / elapsed / 1e6:.2f} MB/s "
          f"of serialized payload over {elapsed:.2f} s")
    print(f"bag: {size / 1e6:.1f} MB in {len(bag.files)} file(s) "
          f"(payload {payload / 1e6:.1f} MB, ratio {payload / max(size, 1):.2f})")
    print(f"recorder CPU: {cpu.ru_utime + cpu.ru_stime:.1f} s "
          f"({100 * (cpu.ru_utime + cpu.ru_stime) / elapsed:.0f} % of one core over the "
          f"publishing time, includes start-up)")
    print(f"read back with BagReader in {t_read:.2f} s")
    if args.keep is None:
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        print(f"bag kept in {bag_dir}; recorder log {log_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
