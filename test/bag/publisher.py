"""A publisher process for the recorder tests: ``python -m test.bag.publisher N_IMU N_CLOUD``.

Publishes a latched String first, waits until /imu and /points each have a subscriber (the
recorder) plus a second, then IMU at 200 Hz with a cloud every N_IMU/N_CLOUD IMU messages
(the messages of :mod:`test.bag.helpers`), and prints ``published I C`` when done.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import String

from test.bag.helpers import chatter, cloud, imu


def main() -> int:
    n_imu, n_cloud = int(sys.argv[1]), int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
    pub_s = node.create_publisher(String, "/chatter", latched)
    pub_i = node.create_publisher(Imu, "/imu", 500)
    pub_c = node.create_publisher(PointCloud2, "/points", 50)
    pub_s.publish(chatter())
    end = time.monotonic() + 60
    while time.monotonic() < end and (pub_i.get_subscription_count() == 0
                                      or pub_c.get_subscription_count() == 0):
        time.sleep(0.05)
    print("matched", flush=True)
    time.sleep(1.0)
    every = max(1, n_imu // max(1, n_cloud))
    t0 = time.monotonic()
    sent_c = 0
    for i in range(n_imu):
        pub_i.publish(imu(i))
        if i % every == 0 and sent_c < n_cloud:
            pub_c.publish(cloud(sent_c))
            sent_c += 1
        time.sleep(max(0.0, t0 + (i + 1) * 0.005 - time.monotonic()))
    pub_i.wait_for_all_acked(Duration(seconds=5))
    pub_c.wait_for_all_acked(Duration(seconds=5))
    print(f"published {n_imu} {sent_c}", flush=True)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
