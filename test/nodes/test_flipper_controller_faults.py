"""flipper_controller against hostile input: no message stops it or leaves a policy command
as its last word (the real node process on Fast DDS, and in-process for its exit)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import rclpy
from creps_ros_interfaces.msg import Certificate, CertificateEvent
from nav_msgs.msg import Odometry
from rclpy.context import Context
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header

from creps_ros.core.flipper_policy import DEFAULT_LIMITS
from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import NodeProcess, RosDriver, next_domain_id
from test.nodes.test_flipper_controller_node import OMEGA, flat_ground_scan

SAFE = [0.0, 0.0, 0.0, 0.0]


def bad_certificates(key: bytes, now: float) -> list[Certificate]:
    """Certificates with hostile field values (issue 17 ended the node with their JSON
    forms: a non-ASCII MAC, deep nesting, a 5000-digit number): each is refused as
    malformed before its MAC is computed."""
    genuine = issue_certificate(key, OMEGA, candidate_id="g", now=now, validity_s=60.0,
                                model_id="m")
    return [certificate_to_msg(dataclasses.replace(genuine, **change)) for change in (
        {"mac": "é" * 64},
        {"omega": (float("nan"), *OMEGA[1:])},
        {"nonce": "n" * 100_000, "issued_at": float("inf")},
    )]


def empty_cloud() -> PointCloud2:
    msg = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))
    msg.width, msg.row_step = 0, 0
    return msg


def odometry(qx: float = 0.0) -> Odometry:
    odom = Odometry()
    odom.pose.pose.position.z = 0.092
    odom.pose.pose.orientation.x = qx
    odom.pose.pose.orientation.w = 1.0
    return odom


def imu(pitch: float = -0.1) -> Imu:
    msg = Imu()
    msg.orientation.y, msg.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
    return msg


def within_limits(command: list[float]) -> bool:
    lo, hi = DEFAULT_LIMITS
    return len(command) == 4 and all(math.isfinite(v) and lo <= v <= hi for v in command)


@pytest.mark.parametrize("map_process", ["true", "false"])
def test_hostile_messages_leave_the_node_up_and_commanding(tmp_path, map_process):
    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    key = load_key(key_path)
    proc = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path, [
        "--params-file", "config/flipper_controller.yaml", "-p", f"key_file:={key_path}",
        "-p", "rate_hz:=20.0", "-p", "points_timeout:=30.0", "-p", "imu_timeout:=5.0",
        "-p", "odom_timeout:=5.0", "-p", f"map_process:={map_process}"])
    driver = RosDriver(domain)
    try:
        n = driver.node
        imu_pub = n.create_publisher(Imu, "imu", 10)
        odom_pub = n.create_publisher(Odometry, "odom", 10)
        cloud_pub = n.create_publisher(PointCloud2, "points", 10)
        cert_pub = n.create_publisher(Certificate, "certified_policy", 10)
        commands, events = [], []
        n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                              lambda m: commands.append(list(m.data)), 50)
        n.create_subscription(CertificateEvent, "flipper_controller/certificate_events",
                              events.append, 10)
        assert driver.pump(60.0, until=lambda: cert_pub.get_subscription_count() > 0
                           and len(commands) > 0), proc.log()
        scan = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))

        def inputs():
            odom_pub.publish(odometry())
            imu_pub.publish(imu())
            cloud_pub.publish(scan)

        def now() -> float:
            return n.get_clock().now().nanoseconds * 1e-9

        def policy_runs(rear_bias: float) -> bool:
            return bool(commands) and commands[-1][2] == pytest.approx(rear_bias)

        cert_pub.publish(certificate_to_msg(issue_certificate(
            key, OMEGA, candidate_id="first", now=now(), validity_s=60.0, model_id="m")))
        assert driver.pump(60.0, inputs, until=lambda: policy_runs(-0.2)), proc.log()

        # the messages that each ended the node, among good inputs
        for text in bad_certificates(key, now()):
            cert_pub.publish(text)
        cloud_pub.publish(empty_cloud())
        odom_pub.publish(odometry(qx=1e200))
        assert driver.pump(60.0, inputs, until=lambda: len(events) >= 4), proc.log()
        assert [e.accepted for e in events] == [True, False, False, False]
        assert all(e.reason.startswith("malformed") for e in events[1:])
        driver.pump(1.0, inputs)
        assert proc.alive(), proc.log()

        # still listening and commanding: the next genuine policy runs on fresh map answers
        cert_pub.publish(certificate_to_msg(issue_certificate(
            key, [*OMEGA[:5], -0.1], candidate_id="second", now=now(), validity_s=60.0,
            model_id="m")))
        assert driver.pump(60.0, inputs, until=lambda: policy_runs(-0.1)), proc.log()
        assert proc.alive() and all(within_limits(c) for c in commands)
        assert "Traceback" not in proc.log()
    finally:
        driver.close()
        code = proc.stop()
    assert code == 0, proc.log_path.read_text()


@pytest.fixture
def bare_controller(tmp_path):
    """A FlipperController in this process whose main-thread callbacks the test calls itself
    (map in this process); its command thread runs, a driver listens."""
    from creps_ros.nodes.flipper_controller import FlipperController

    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, args=[
        "--ros-args", "--params-file", "config/flipper_controller.yaml",
        "-p", f"key_file:={key_path}", "-p", "imu_timeout:=5.0", "-p", "odom_timeout:=5.0",
        "-p", "points_timeout:=30.0", "-p", "map_process:=false"])
    node = FlipperController(context=ctx)
    driver = RosDriver(domain)
    yield node, driver, load_key(key_path)
    driver.close()
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def test_the_last_command_of_a_stopping_controller_is_the_safe_pose(bare_controller):
    node, driver, key = bare_controller
    n = driver.node
    imu_pub = n.create_publisher(Imu, "imu", 10)
    commands = []
    n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                          lambda m: commands.append(list(m.data)), 50)
    assert driver.pump(60.0, until=lambda: imu_pub.get_subscription_count() > 0
                       and len(commands) > 0)
    node.odom_callback(odometry())
    node.points_callback(points_to_cloud(flat_ground_scan(), Header(frame_id="laser")))
    node.certificate_callback(certificate_to_msg(issue_certificate(
        key, OMEGA, candidate_id="c", now=node._now(), validity_s=60.0, model_id="m")))
    assert driver.pump(60.0, lambda: imu_pub.publish(imu()),
                       until=lambda: commands[-1][2] == pytest.approx(-0.2))
    node.destroy_node()              # as run_node does when a callback raised
    assert driver.pump(10.0, until=lambda: commands[-1] == SAFE)
    n_after = len(commands)
    driver.pump(0.5, lambda: imu_pub.publish(imu()))
    assert len(commands) == n_after  # nothing after it
    node.destroy_node()              # a second call does nothing
