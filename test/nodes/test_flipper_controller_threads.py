"""flipper_controller's command thread: IMU -> command and the watchdog keep working while
the main thread is busy with a scan, and while the terrain map process is killed and
restarted (in-process node, driver on its own context)."""

from __future__ import annotations

import math
import os
import signal
import threading

import pytest
from creps_ros_interfaces.msg import Certificate, CertificateEvent
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header

from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import issue_certificate
from test.nodes.test_flipper_controller_node import OMEGA, flat_ground_scan


def _inputs_and_commands(driver):
    """Publishers of the controller's inputs and the list its commands arrive in, once the
    controller is matched and commanding."""
    n = driver.node
    imu_pub = n.create_publisher(Imu, "imu_data", 10)
    odom_pub = n.create_publisher(Odometry, "odom", 10)
    cloud_pub = n.create_publisher(PointCloud2, "points", 10)
    cert_pub = n.create_publisher(Certificate, "certified_policy", 10)
    commands = []
    n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                          lambda m: commands.append(list(m.data)), 50)
    assert driver.pump(60.0, until=lambda: imu_pub.get_subscription_count() > 0
                       and cert_pub.get_subscription_count() > 0 and len(commands) > 0)
    return imu_pub, odom_pub, cloud_pub, cert_pub, commands


def test_commands_and_watchdog_run_while_the_main_thread_is_busy(controller):
    node, driver, key = controller
    n = driver.node
    imu_pub, odom_pub, cloud_pub, cert_pub, commands = _inputs_and_commands(driver)
    state = {"pitch": -0.1, "imu": True, "scan": True}
    scan = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))

    def publish_inputs():
        odom = Odometry()
        odom.pose.pose.position.z = 0.092
        odom.pose.pose.orientation.w = 1.0
        odom_pub.publish(odom)
        if state["imu"]:
            p = state["pitch"]
            imu = Imu()
            imu.orientation.y, imu.orientation.w = math.sin(p / 2), math.cos(p / 2)
            imu_pub.publish(imu)
        if state["scan"]:
            cloud_pub.publish(scan)

    cert_pub.publish(certificate_to_msg(issue_certificate(
        key, OMEGA, candidate_id="c", now=n.get_clock().now().nanoseconds * 1e-9,
        validity_s=60.0, model_id="m")))
    assert driver.pump(60.0, publish_inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
    front = commands[-1][0]
    assert front == pytest.approx(0.5 * -0.1 + 0.3, abs=0.07)

    # the next scan keeps the main thread busy in Python until released (with map_process
    # the octomap insert is in the child, but the main thread still converts every cloud,
    # and map_process:=false puts the insert back here); the IMU keeps coming, with a new
    # pitch
    busy, release = threading.Event(), threading.Event()
    on_points = node.loop.on_points

    def slow_on_points(now, points):
        busy.set()
        while not release.is_set():
            sum(range(1000))
        return on_points(now, points)

    # odometry arrives on the main thread too, so it goes stale while the scan blocks it:
    # the IMU watchdog under test gets its 0.3 s, odometry's (0.5 s) is lifted, else the
    # checks below race it on a loaded machine
    node.loop.reconfigure(odom_timeout=60.0)
    node.loop.on_points = slow_on_points
    assert driver.pump(60.0, publish_inputs, until=busy.is_set)
    state["scan"] = False
    state["pitch"] = 0.1
    try:
        # commands follow the IMU while the scan is being processed ...
        assert driver.pump(60.0, publish_inputs,
                           until=lambda: commands[-1][0] == pytest.approx(front + 0.1))
        assert not release.is_set() and busy.is_set()
        # ... and the watchdog still sends the safe pose when the IMU stops
        state["imu"] = False
        assert driver.pump(60.0, publish_inputs, until=lambda: commands[-1] == [0.0] * 4)
        state["imu"] = True
        assert driver.pump(60.0, publish_inputs,
                           until=lambda: commands[-1][0] == pytest.approx(front + 0.1))
    finally:
        release.set()
    # the main thread finishes the scan and goes on (the certificate events still work)
    events = []
    n.create_subscription(CertificateEvent, "flipper_controller/certificate_events",
                          events.append, 10)
    # (re-sent until the new subscription has matched and an event arrives)
    assert driver.pump(60.0, lambda: (publish_inputs(), cert_pub.publish(
        Certificate(format="not a certificate"))), until=lambda: len(events) > 0)


def test_a_killed_map_process_gives_the_safe_pose_until_its_successor_has_a_scan(controller):
    node, driver, key = controller
    n = driver.node
    imu_pub, odom_pub, cloud_pub, cert_pub, commands = _inputs_and_commands(driver)
    scan = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))
    state = {"scan": True}

    def publish_inputs():
        odom = Odometry()
        odom.pose.pose.position.z = 0.092
        odom.pose.pose.orientation.w = 1.0
        odom_pub.publish(odom)
        imu = Imu()
        imu.orientation.y, imu.orientation.w = math.sin(-0.05), math.cos(-0.05)
        imu_pub.publish(imu)
        if state["scan"]:
            cloud_pub.publish(scan)

    cert_pub.publish(certificate_to_msg(issue_certificate(
        key, OMEGA, candidate_id="c", now=n.get_clock().now().nanoseconds * 1e-9,
        validity_s=60.0, model_id="m")))
    assert driver.pump(60.0, publish_inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
    worker = node.loop.map
    first = worker.pid
    assert first is not None
    # no scans while the child dies and restarts: the commands fall to the safe pose and
    # stay there (the new child's map is empty), the command thread keeps running. (The
    # scans received are inserted first: a scan still queued at the death would go to the
    # new child.)
    state["scan"] = False
    driver.pump(0.3, publish_inputs)
    assert worker.wait_idle()
    os.kill(first, signal.SIGKILL)
    assert driver.pump(60.0, publish_inputs, until=lambda: commands[-1] == [0.0] * 4)
    assert driver.pump(60.0, publish_inputs,
                       until=lambda: worker.restarts == 1 and worker.pid not in (None, first))
    n_before = len(commands)
    assert driver.pump(60.0, publish_inputs, until=lambda: len(commands) > n_before + 5)
    assert commands[-1] == [0.0] * 4
    # scans again: the restarted map fills and the policy runs again
    state["scan"] = True
    assert driver.pump(60.0, publish_inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
    assert commands[-1][0] == pytest.approx(0.5 * -0.1 + 0.3, abs=0.07)
