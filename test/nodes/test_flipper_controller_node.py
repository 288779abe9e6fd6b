"""flipper_controller as a real process on Fast DDS: watchdog and certificates."""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from creps_ros_interfaces.msg import Certificate, CertificateEvent
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header

from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import NodeProcess, RosDriver, next_domain_id

OMEGA = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]


def flat_ground_scan() -> np.ndarray:
    """Ground points ahead of a base at the origin, in the laser frame (mount 0.14, 0, 0.16
    as in config/flipper_controller.yaml; base_link 0.092 above ground)."""
    xs, ys = np.meshgrid(np.linspace(0.2, 1.2, 60), np.linspace(-0.3, 0.3, 20))
    world = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    return world - np.array([0.14, 0.0, 0.092 + 0.16])


@pytest.fixture
def graph(tmp_path):
    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    node = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path, [
        "--params-file", "config/flipper_controller.yaml",
        "-p", f"key_file:={key_path}", "-p", "imu_timeout:=0.3", "-p", "rate_hz:=20.0",
        # the IMU watchdog is under test; the others are lifted so that a process
        # descheduled on a loaded machine does not trip them near a check
        "-p", "odom_timeout:=5.0", "-p", "points_timeout:=30.0"])
    driver = RosDriver(domain)
    yield driver, node, load_key(key_path)
    driver.close()
    node.stop()


def test_watchdog_and_certificates_across_processes(graph):
    driver, proc, key = graph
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

    pitch = -0.1
    imu_on = {"on": True}

    def publish_inputs():
        now = n.get_clock().now().to_msg()
        odom = Odometry()
        odom.header.stamp = now
        odom.pose.pose.position.z = 0.092
        odom.pose.pose.orientation.w = 1.0
        odom_pub.publish(odom)
        if imu_on["on"]:
            imu = Imu()
            imu.header.stamp = now
            imu.orientation.y, imu.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
            imu_pub.publish(imu)
        cloud_pub.publish(points_to_cloud(flat_ground_scan(), Header(frame_id="laser")))

    # inputs but no certified policy: the safe pose
    driver.pump(1.0, publish_inputs)
    assert commands[-1] == [0.0, 0.0, 0.0, 0.0]

    # a forged certificate is rejected, nothing changes
    forged = issue_certificate(bytes(32), [0, 0, 1.4, 0, 0, 1.4], candidate_id="forged", now=0.0,
                   validity_s=1e3, model_id="m")
    genuine = issue_certificate(key, OMEGA, candidate_id="genuine",
                                now=driver.node.get_clock().now().nanoseconds * 1e-9,
                                validity_s=60.0, model_id="m")
    cert_pub.publish(certificate_to_msg(forged))
    assert driver.pump(30.0, publish_inputs, until=lambda: len(events) >= 1)
    assert not events[0].accepted and "bad_mac" in events[0].reason
    driver.pump(0.5, publish_inputs)
    assert commands[-1] == [0.0, 0.0, 0.0, 0.0]

    # the genuine one is accepted and the policy runs
    cert_pub.publish(certificate_to_msg(genuine))
    assert driver.pump(30.0, publish_inputs, until=lambda: len(events) >= 2)
    assert events[1].accepted and events[1].candidate_id == "genuine"
    front = 0.5 * pitch + 2.0 * 0.0 + 0.3
    assert driver.pump(30.0, publish_inputs, until=lambda: commands[-1][2] == pytest.approx(
        -0.2) and commands[-1][0] == pytest.approx(front, abs=0.07)), commands[-5:]
    # (front: the height ahead is ~0 +- a voxel)
    assert commands[-1][0] == commands[-1][1] and commands[-1][2] == commands[-1][3]

    # replaying the genuine certificate is rejected, the policy stays
    cert_pub.publish(certificate_to_msg(genuine))
    assert driver.pump(30.0, publish_inputs, until=lambda: len(events) >= 3)
    assert not events[2].accepted and "replayed" in events[2].reason

    # the IMU stops: the watchdog falls back to the safe pose ...
    # (and says why: the warning of its kind may wait out warn_period, 2 s, after the
    # watchdog's warnings at start-up)
    imu_on["on"] = False
    assert driver.pump(30.0, publish_inputs, until=lambda: commands[-1] == [0.0] * 4
                       and "imu stale" in proc.log()), proc.log()
    # ... and recovers by itself when it resumes
    imu_on["on"] = True
    assert driver.pump(30.0, publish_inputs,
                       until=lambda: commands[-1][2] == pytest.approx(-0.2))



def test_missing_key_file_is_a_clear_error(tmp_path):
    domain = next_domain_id()
    node = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path,
                       ["--params-file", "config/flipper_controller.yaml",
                        "-p", f"key_file:={tmp_path / 'nope.key'}"])
    node.proc.wait(30)
    assert node.proc.returncode == 1
    log = node.log()
    assert "key file not found" in log and "Traceback" not in log
    node.stop()


def descendants(pid: int) -> set[int]:
    """Process ids of all live descendants of ``pid`` (from /proc)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = {int(c) for c in (task / "children").read_text().split()}
            except (FileNotFoundError, ProcessLookupError):
                continue
            todo += kids - out
            out |= kids
    return out


def cmdline(pid: int) -> bytes:
    """The command line of ``pid`` (empty once it is gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return b""


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stopping_the_node_stops_its_map_process(tmp_path, sig):
    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    node = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path, [
        "--params-file", "config/flipper_controller.yaml", "-p", f"key_file:={key_path}"])
    try:
        # (a child between fork and exec still shows the node's own command line: wait for
        # the map process's)
        end = time.monotonic() + 60
        while time.monotonic() < end and not any(
                b"creps_ros.control.map_worker" in cmdline(k)
                for k in descendants(node.proc.pid)):
            time.sleep(0.05)
        kids = descendants(node.proc.pid)
        cmdlines = [cmdline(k) for k in kids]
        assert any(b"creps_ros.control.map_worker" in c for c in cmdlines), (cmdlines, node.log())
        # the node has finished starting up (it logs that last, just before spinning)
        end = time.monotonic() + 60
        while time.monotonic() < end and "flipper controller up" not in node.log():
            time.sleep(0.05)
        assert "flipper controller up" in node.log(), node.log()
        time.sleep(0.5)
    finally:
        # a clean stop takes ~0.6 s on an idle machine; the limit only catches a hang
        code = node.stop(sig, timeout=60.0)
    log = node.log_path.read_text()
    assert code == 0, log
    assert not [k for k in kids if alive(k)], log
    assert "Traceback" not in log and "died" not in log, log
