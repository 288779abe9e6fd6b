"""flipper_controller's typed topics as a real process on Fast DDS: ~/state
(ControllerState), ~/active_policy (ActivePolicy, latched), ~/certificate_events
(CertificateEvent), ~/markers (visualization_msgs/MarkerArray) and /diagnostics (the tilt
shield's latch and release)."""

from __future__ import annotations

import math

import pytest
from creps_ros_interfaces.msg import ActivePolicy, Certificate, CertificateEvent, ControllerState
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header
from visualization_msgs.msg import Marker, MarkerArray

from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import NodeProcess, RosDriver, next_domain_id
from test.nodes.test_flipper_controller_node import OMEGA, flat_ground_scan

PITCH = -0.1
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


def start(tmp_path, *params: str):
    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    proc = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path, [
        "--params-file", "config/flipper_controller.yaml", "-p", f"key_file:={key_path}",
        # no watchdog is under test here: generous timeouts, so that a process descheduled
        # on a loaded machine does not drop the policy near a check
        "-p", "imu_timeout:=5.0", "-p", "odom_timeout:=5.0", "-p", "points_timeout:=30.0",
        "-p", "rate_hz:=20.0", *sum((["-p", p] for p in params), [])])
    return proc, RosDriver(domain), load_key(key_path)


class Inputs:
    """Odometry, IMU (pitch -0.1) and a flat ground scan, as the robot would send."""

    def __init__(self, driver: RosDriver) -> None:
        n = self.node = driver.node
        self.imu = n.create_publisher(Imu, "imu", 10)
        self.odom = n.create_publisher(Odometry, "odom", 10)
        self.cloud = n.create_publisher(PointCloud2, "points", 10)
        self.cert = n.create_publisher(Certificate, "certified_policy", 10)
        self.pitch = PITCH

    def __call__(self) -> None:
        now = self.node.get_clock().now().to_msg()
        odom = Odometry()
        odom.header.stamp = now
        odom.pose.pose.position.z = 0.092
        odom.pose.pose.orientation.w = 1.0
        self.odom.publish(odom)
        imu = Imu()
        imu.header.stamp = now
        imu.orientation.y = math.sin(self.pitch / 2)
        imu.orientation.w = math.cos(self.pitch / 2)
        self.imu.publish(imu)
        self.cloud.publish(points_to_cloud(flat_ground_scan(), Header(frame_id="laser")))


@pytest.fixture
def controller(tmp_path):
    proc, driver, key = start(tmp_path, "markers_rate_hz:=10.0")
    yield proc, driver, key
    driver.close()
    proc.stop()


def test_state_active_policy_events_and_markers_are_typed(controller):
    proc, driver, key = controller
    n = driver.node
    inputs = Inputs(driver)
    states, events, markers, commands = [], [], [], []
    n.create_subscription(ControllerState, "flipper_controller/state", states.append, 50)
    n.create_subscription(CertificateEvent, "flipper_controller/certificate_events",
                          events.append, 10)
    n.create_subscription(MarkerArray, "flipper_controller/markers", markers.append, 10)
    n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                          lambda m: commands.append(list(m.data)), 50)
    assert driver.pump(30.0, inputs, until=lambda: inputs.cert.get_subscription_count() > 0
                       and len(states) > 5 and len(markers) > 0), proc.log()

    # no policy yet: the safe pose, in the base frame, stamped on the node's clock
    s = states[-1]
    assert s.header.frame_id == "base_link" and s.header.stamp.sec > 0
    assert s.mode == ControllerState.MODE_SAFE and not s.saturated
    assert (s.front, s.rear) == (0.0, 0.0)

    cert_pub = inputs.cert
    cert_pub.publish(Certificate(format="not a certificate"))
    genuine = issue_certificate(key, OMEGA, candidate_id="genuine",
                                now=n.get_clock().now().nanoseconds * 1e-9, validity_s=60.0,
                                model_id="m1")
    cert_pub.publish(certificate_to_msg(genuine))
    assert driver.pump(10.0, inputs, until=lambda: len(events) >= 2), proc.log()
    assert not events[0].accepted and events[0].reason.startswith("malformed")
    assert events[0].candidate_id == "" and list(events[0].omega) == []
    assert events[1].accepted and events[1].candidate_id == "genuine"
    assert list(events[1].omega) == OMEGA and events[1].header.stamp.sec > 0

    # the policy runs: the state says so and carries the commanded angles
    assert driver.pump(10.0, inputs, until=lambda: states[-1].mode
                       == ControllerState.MODE_POLICY), proc.log()
    n_states = len(states)
    driver.pump(0.5, inputs)
    s = states[-1]
    assert len(states) > n_states and s.mode == ControllerState.MODE_POLICY
    assert s.pitch == pytest.approx(PITCH)
    assert abs(s.height_ahead) < 0.05                       # flat ground +- a voxel
    assert s.front == pytest.approx(0.5 * PITCH + 2.0 * s.height_ahead + 0.3)
    assert driver.pump(10.0, inputs, until=lambda: [s.front, s.front, s.rear, s.rear]
                       in commands)

    # a late subscriber still gets the active policy (transient local)
    active = []
    n.create_subscription(ActivePolicy, "flipper_controller/active_policy", active.append,
                          LATCHED)
    assert driver.pump(10.0, inputs, until=lambda: bool(active)), proc.log()
    assert active[-1].candidate_id == "genuine" and list(active[-1].omega) == OMEGA
    assert active[-1].model_id == "m1" and active[-1].activated_at == events[1].header.stamp

    # markers: in the base frame, the probe sphere on the ground 0.45 m ahead, its height
    # as text, the two flipper arrows at the commanded angles
    n_markers = len(markers)
    assert driver.pump(5.0, inputs, until=lambda: len(markers) > n_markers + 1)
    by_id = {m.id: m for m in markers[-1].markers}
    assert sorted(by_id) == [0, 1, 2, 3]
    assert all(m.header.frame_id == "base_link" and m.action == Marker.ADD
               for m in by_id.values())
    sphere, text, front, rear = (by_id[i] for i in range(4))
    assert sphere.type == Marker.SPHERE and text.type == Marker.TEXT_VIEW_FACING
    assert front.type == rear.type == Marker.ARROW
    assert sphere.pose.position.x == pytest.approx(0.45, abs=0.05)
    assert sphere.pose.position.z == pytest.approx(-0.092 + 0.45 * math.sin(PITCH),
                                                   abs=0.06)
    assert text.text.startswith("height ") and text.text.endswith(" m")
    tip = front.points[1]
    assert front.points[0].x == pytest.approx(0.25) and tip.x > 0.25
    assert tip.z > 0.0                                       # the policy raised it
    assert rear.points[0].x == pytest.approx(-0.25) and rear.points[1].x < -0.25


def test_markers_are_off_at_rate_zero(tmp_path):
    proc, driver, _key = start(tmp_path, "markers_rate_hz:=0.0")
    try:
        inputs = Inputs(driver)
        states, markers = [], []
        driver.node.create_subscription(ControllerState, "flipper_controller/state",
                                        states.append, 50)
        driver.node.create_subscription(MarkerArray, "flipper_controller/markers",
                                        markers.append, 10)
        assert driver.pump(30.0, inputs, until=lambda: len(states) > 5), proc.log()
        driver.pump(1.0, inputs)
        assert markers == []
    finally:
        driver.close()
        proc.stop()


def test_the_tilt_shield_latches_and_releases_in_state_commands_and_diagnostics(tmp_path):
    """A body pitched 40 deg nose up (latch 35): MODE_SHIELD and the recovery pose on the
    command topic, an ERROR status naming the shield on /diagnostics; back at -0.1 rad
    (below the release threshold, 25): the safe pose (that policy latched it), WARN; a
    newly certified policy runs, status OK."""
    proc, driver, key = start(tmp_path, "recovery_pose:=[0.2, -0.2]")
    try:
        n = driver.node
        inputs = Inputs(driver)
        states, commands, diagnostics = [], [], []
        n.create_subscription(ControllerState, "flipper_controller/state", states.append, 50)
        n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                              lambda m: commands.append(list(m.data)), 50)
        n.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diagnostics.extend(m.status), 50)
        assert driver.pump(30.0, inputs, until=lambda: inputs.cert.get_subscription_count()
                           > 0 and len(states) > 5), proc.log()
        inputs.cert.publish(certificate_to_msg(issue_certificate(
            key, OMEGA, candidate_id="c", now=n.get_clock().now().nanoseconds * 1e-9,
            validity_s=60.0, model_id="m")))
        assert driver.pump(10.0, inputs, until=lambda: states[-1].mode
                           == ControllerState.MODE_POLICY), proc.log()
        inputs.pitch = -math.radians(40.0)
        assert driver.pump(10.0, inputs, until=lambda: states[-1].mode
                           == ControllerState.MODE_SHIELD), proc.log()
        assert (states[-1].front, states[-1].rear) == pytest.approx((0.2, -0.2))
        assert driver.pump(5.0, inputs, until=lambda: [0.2, 0.2, -0.2, -0.2] in commands)
        assert driver.pump(5.0, inputs, until=lambda: any(
            d.level == DiagnosticStatus.ERROR and "tilt shield latched" in d.message
            for d in diagnostics)), proc.log()
        shielded = next(d for d in diagnostics if d.level == DiagnosticStatus.ERROR)
        assert shielded.name == "flipper_controller"
        values = {v.key: v.value for v in shielded.values}
        assert values["mode"] == "shield" and float(values["tilt_deg"]) == pytest.approx(40.0)
        n_diag = len(diagnostics)
        inputs.pitch = PITCH                                 # released: the safe pose,
        assert driver.pump(10.0, inputs, until=lambda: states[-1].mode
                           == ControllerState.MODE_SAFE), proc.log()
        assert driver.pump(5.0, inputs, until=lambda: any(
            d.level == DiagnosticStatus.WARN and "latched the tilt shield" in d.message
            for d in diagnostics[n_diag:])), proc.log()
        inputs.cert.publish(certificate_to_msg(issue_certificate(   # until a new policy
            key, OMEGA, candidate_id="c2", now=n.get_clock().now().nanoseconds * 1e-9,
            validity_s=60.0, model_id="m")))
        assert driver.pump(10.0, inputs, until=lambda: states[-1].mode
                           == ControllerState.MODE_POLICY), proc.log()
        assert driver.pump(5.0, inputs, until=lambda: any(
            d.level == DiagnosticStatus.OK for d in diagnostics[n_diag:])), proc.log()
    finally:
        driver.close()
        proc.stop()


def test_non_finite_points_are_counted_on_diagnostics_not_warned(tmp_path):
    """A non-dense cloud (beams without a return are NaN, as the rover's laser gives them)
    is normal input: its points are counted on /diagnostics and nothing is logged (was a
    warning every 2 s). A cloud marked dense that holds NaN is malformed: a warning."""
    import numpy as np

    proc, driver, _ = start(tmp_path, "diagnostics_period:=0.2")
    try:
        n = driver.node
        inputs = Inputs(driver)
        diagnostics = []
        n.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: diagnostics.extend(m.status), 50)
        scan = flat_ground_scan()
        scan[::4] = np.nan                     # 300 of 1200 beams without a return

        def send() -> None:
            inputs()
            inputs.cloud.publish(points_to_cloud(scan, Header(frame_id="laser")))

        def counted() -> dict:
            values = [{v.key: v.value for v in d.values} for d in diagnostics]
            return next((v for v in reversed(values)
                         if int(v.get("scans_with_nonfinite_points", 0)) >= 3), {})

        assert driver.pump(60.0, send, period=0.1, until=lambda: bool(counted())), proc.log()
        got = counted()
        assert int(got["nonfinite_points_dropped"]) == 300 * int(
            got["scans_with_nonfinite_points"])
        assert "non-finite" not in proc.log()
        dense = points_to_cloud(scan, Header(frame_id="laser"))
        dense.is_dense = True                  # says dense, is not
        inputs.cloud.publish(dense)
        assert driver.pump(10.0, inputs, until=lambda: "marked dense holds 300 non-finite"
                           in proc.log()), proc.log()
    finally:
        driver.close()
        proc.stop()
