"""flipper_controller's parameters tell the truth: each one set on a running node through the
parameter service is either refused (read-only) or applied; and no parameter change (not
even ``use_sim_time``) and no stopped ``/clock`` switches the watchdog off. Also the size
caps that come before any work (cloud points, certificate length). In-process node, driver
on its own context; no timing thresholds."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from creps_ros_interfaces.msg import Certificate, CertificateEvent
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, PointCloud2
from std_msgs.msg import Float64MultiArray, Header

import creps_ros.nodes.flipper_controller as fc
from creps_ros.nodes.conversions import points_to_cloud
from creps_ros.nodes.safety_messages import certificate_to_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import RosDriver, next_domain_id, spin_in_background, stop_background
from test.nodes.test_flipper_controller_node import OMEGA, flat_ground_scan

SAFE = [0.0, 0.0, 0.0, 0.0]

#: a value different from the default for every read-only parameter
READ_ONLY = {
    "joint_names": ["front_a", "front_b", "rear_a", "rear_b"],
    "safe_pose": [0.1, 0.1],
    "flipper_limits": [-0.5, 0.5],
    "laser_mount": [0.2, 0.0, 0.2, 0.0, 0.0, 0.0],
    "base_height": 0.1,
    "lookahead": 0.3,
    "front_offset": 0.3,
    "base_frame": "base_footprint",
    "flipper_axle_x": 0.3,
    "flipper_length": 0.3,
    "markers_rate_hz": 1.0,
    "map_resolution": 0.05,
    "map_box_half_extent": 1.0,
    "map_process": False,
    "key_file": "/tmp/other.key",
    "nonce_file": "/tmp/other_nonces.json",
    "lockstep": True,
    "start_enabled": False,
    "shield": False,
    "shield_latch_deg": 40.0,
    "shield_release_deg": 20.0,
    "recovery_pose": [0.2, -0.2],
    "diagnostics_period": 2.0,
}
LIVE = ["rate_hz", "imu_timeout", "odom_timeout", "points_timeout", "max_probe_offset",
        "max_imu_stamp_offset", "warn_period", "max_cloud_points"]


def test_every_parameter_is_read_only_or_applied_and_tested():
    specs = {s.name: s for s in fc.PARAMS}
    assert {n for n, s in specs.items() if s.read_only} == set(READ_ONLY)
    assert set(fc.LIVE_PARAMS) == set(LIVE) == set(specs) - set(READ_ONLY)


def _start(tmp_path, extra: list[str]):
    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, args=[
        "--ros-args", "--params-file", "config/flipper_controller.yaml",
        "-p", f"key_file:={key_path}", "-r", "imu:=imu_data", *extra])
    node = fc.FlipperController(context=ctx)
    executor, thread = spin_in_background(node, ctx)
    driver = RosDriver(domain, name="param_driver")
    client = AsyncParameterClient(driver.node, "flipper_controller")
    assert driver.pump(30.0, until=client.services_are_ready)

    def stop():
        driver.close()
        stop_background(executor, thread, node, ctx)

    return node, driver, client, load_key(key_path), stop


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    """One controller (map in this process) for the per-parameter tests."""
    node, driver, client, key, stop = _start(tmp_path_factory.mktemp("params"),
                                             ["-p", "map_process:=false"])
    yield node, driver, client
    stop()


def set_param(driver: RosDriver, client: AsyncParameterClient, name: str, value):
    """Set one parameter through the node's parameter service; its SetParametersResult."""
    future = client.set_parameters([Parameter(name, value=value)])
    assert driver.pump(30.0, until=future.done)
    return future.result().results[0]


@pytest.mark.parametrize("name", sorted(READ_ONLY))
def test_a_read_only_parameter_is_refused_and_keeps_its_value(running, name):
    node, driver, client = running
    before = node.get_parameter(name).value
    result = set_param(driver, client, name, READ_ONLY[name])
    assert not result.successful and "read-only" in result.reason
    after = node.get_parameter(name).value
    assert list(after) == list(before) if isinstance(before, list | tuple) else after == before


def test_start_enabled_is_refused_and_enable_is_the_run_time_switch(running):
    node, driver, client = running
    assert not set_param(driver, client, "start_enabled", False).successful
    assert node.loop.enabled is True


def test_joint_names_are_refused_and_the_command_layout_stays(running):
    node, driver, client = running
    assert not set_param(driver, client, "joint_names", ["rear_x", "front_x"]).successful
    assert node.joint_names == fc.JOINTS and len(node._is_front) == 4


@pytest.mark.parametrize("name", ["imu_timeout", "odom_timeout", "points_timeout",
                                  "max_probe_offset", "max_imu_stamp_offset"])
def test_a_timeout_is_applied_to_the_loop(running, name):
    node, driver, client = running
    value = 0.77 if name != "max_probe_offset" else 0.33
    before = getattr(node.loop.config, name)
    assert set_param(driver, client, name, value).successful
    assert getattr(node.loop.config, name) == value
    # out of range: refused, the applied value stays
    assert not set_param(driver, client, name, 1e6).successful
    assert getattr(node.loop.config, name) == value
    assert set_param(driver, client, name, before).successful


def test_imu_timeout_changes_what_counts_as_stale(running):
    node, driver, client = running
    loop = node.loop
    loop.on_imu(100.0, (0.0, 0.0, 0.0, 1.0))       # only the test feeds this loop's IMU
    assert set_param(driver, client, "imu_timeout", 0.5).successful
    assert any(r.startswith("imu stale") for r in loop.step(101.0).reasons)
    assert set_param(driver, client, "imu_timeout", 2.0).successful
    assert not any(r.startswith("imu stale") for r in loop.step(101.0).reasons)


def test_rate_hz_is_applied_to_the_watchdog_timer(running):
    node, driver, client = running
    assert set_param(driver, client, "rate_hz", 5.0).successful
    # the command thread applies it (it owns the timer): two ticks per period
    assert driver.pump(10.0, until=lambda: node._watchdog_timer.timer_period_ns == 100_000_000)
    assert node._schedule.period == pytest.approx(0.2)
    assert set_param(driver, client, "rate_hz", 50.0).successful
    assert driver.pump(10.0, until=lambda: node._watchdog_timer.timer_period_ns == 10_000_000)
    assert node._schedule.period == pytest.approx(0.02)
    assert not set_param(driver, client, "rate_hz", 0.0).successful
    assert node._schedule.period == pytest.approx(0.02)


def test_warn_period_is_applied(running):
    node, driver, client = running
    assert set_param(driver, client, "warn_period", 600.0).successful
    assert node.warnings.period == 600.0
    assert node._warn("test_a", "first")
    assert not node._warn("test_a", "second")         # held back within the period
    assert set_param(driver, client, "warn_period", 0.0).successful
    assert node._warn("test_b", "first")
    assert node._warn("test_b", "second")             # both logged
    set_param(driver, client, "warn_period", 2.0)


def test_max_cloud_points_is_applied_before_conversion(running, monkeypatch):
    node, driver, client = running
    cloud = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))  # 1200 points
    converted = []
    real = fc.cloud_to_points
    monkeypatch.setattr(fc, "cloud_to_points", lambda m: converted.append(1) or real(m))
    assert set_param(driver, client, "max_cloud_points", 1000).successful
    node.points_callback(cloud)
    assert converted == []
    assert set_param(driver, client, "max_cloud_points", 1200).successful
    node.points_callback(cloud)
    assert converted == [1]


def test_a_huge_cloud_is_refused_on_its_header(running, monkeypatch):
    """Was: a 2-3 M-point cloud was converted and inserted (seconds of safe pose)."""
    node, driver, client = running
    assert set_param(driver, client, "max_cloud_points", 50000).successful
    msg = points_to_cloud(np.zeros((1, 3)), Header(frame_id="laser"))
    msg.width, msg.height = 1000, 3000                 # claims 3 M points (data: not read)

    def refuse(_):
        raise AssertionError("converted")

    monkeypatch.setattr(fc, "cloud_to_points", refuse)
    points_time = node.loop._points_time
    node.points_callback(msg)
    assert node.loop._points_time == points_time


def test_an_oversize_certificate_field_is_refused_before_its_mac(running, monkeypatch):
    import creps_ros.safety.certificate as certificate

    node, driver, client = running
    events = []
    driver.node.create_subscription(CertificateEvent, "flipper_controller/certificate_events",
                                    events.append, 10)
    assert driver.pump(30.0, until=lambda: node.event_pub.get_subscription_count() > 0)
    macs = []
    real_mac = certificate.mac_matches
    monkeypatch.setattr(certificate, "mac_matches", lambda key, payload, mac: macs.append(1)
                        or real_mac(key, payload, mac))
    good = issue_certificate(bytes(range(32)), OMEGA, candidate_id="c", now=node._now(),
                             validity_s=60.0, model_id="m")
    macs.clear()
    for change in ({"nonce": "n" * 1_000_000}, {"candidate_id": "c" * 129},
                   {"mac": "0" * 1_000_000}, {"omega": (float("nan"),) * 6}):
        node.certificate_callback(certificate_to_msg(dataclasses.replace(good, **change)))
    assert macs == []                                  # no MAC computed for any of them
    assert driver.pump(30.0, until=lambda: len(events) >= 4)
    assert all(not e.accepted and e.reason.startswith("malformed") for e in events)
    node.certificate_callback(certificate_to_msg(good))   # another key: read, then its MAC
    assert macs == [1]


# ------------------------------------------------------------- clocks


def _inputs(driver):
    n = driver.node
    pubs = (n.create_publisher(Imu, "imu_data", 10), n.create_publisher(Odometry, "odom", 10),
            n.create_publisher(PointCloud2, "points", 10),
            n.create_publisher(Certificate, "certified_policy", 10))
    commands = []
    n.create_subscription(Float64MultiArray, "flipper_position_controller/commands",
                          lambda m: commands.append(list(m.data)), 50)
    return pubs, commands


def test_imu_stamped_far_from_the_clock_is_refused_and_the_flippers_go_safe(tmp_path):
    """Was: an IMU stamped 10 h ahead (or at 1970) kept the policy running, freshness
    judged by arrival alone. Now such a sample is refused: the safe pose once the last
    good one is imu_timeout old, the reason on /diagnostics; a sample stamped now brings
    the policy back."""
    from diagnostic_msgs.msg import DiagnosticArray

    node, driver, client, key, stop = _start(tmp_path, [
        "-p", "imu_timeout:=0.3", "-p", "rate_hz:=20.0", "-p", "points_timeout:=30.0",
        "-p", "map_process:=false"])
    try:
        (imu_pub, odom_pub, cloud_pub, cert_pub), commands = _inputs(driver)
        states = []
        driver.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: states.extend(
            " ".join(kv.value for kv in st.values) for st in m.status), 50)
        assert driver.pump(30.0, until=lambda: imu_pub.get_subscription_count() > 0
                           and cert_pub.get_subscription_count() > 0 and len(commands) > 0)
        scan = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))
        shift = {"s": 0.0}

        def inputs():
            odom = Odometry()
            odom.pose.pose.position.z = 0.092
            odom.pose.pose.orientation.w = 1.0
            odom_pub.publish(odom)
            imu = Imu()
            imu.orientation.y, imu.orientation.w = math.sin(-0.05), math.cos(-0.05)
            sec, nsec = divmod(round((node._now() + shift["s"]) * 1e9), 10**9)
            imu.header.stamp = Time(sec=int(sec), nanosec=int(nsec))
            imu_pub.publish(imu)
            cloud_pub.publish(scan)

        cert_pub.publish(certificate_to_msg(issue_certificate(
            key, OMEGA, candidate_id="c", now=node._now(), validity_s=60.0, model_id="m")))
        assert driver.pump(30.0, inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
        for ahead in (36_000.0, -node._now()):          # 10 h ahead; 1970
            shift["s"] = ahead
            states.clear()
            assert driver.pump(30.0, inputs, until=lambda: commands[-1] == SAFE)
            assert driver.pump(30.0, inputs, until=lambda: any(
                "imu stamp refused" in text for text in states)), states[-3:]
            shift["s"] = 0.0
            assert driver.pump(30.0, inputs,
                               until=lambda: commands[-1][2] == pytest.approx(-0.2))
    finally:
        stop()


@pytest.mark.parametrize("stopped_clock", [False, True])
def test_use_sim_time_on_a_running_controller_leaves_the_watchdog_on(tmp_path, stopped_clock):
    """Was: ``use_sim_time:=true`` sent to a running controller stopped its watchdog timer
    (no /clock: the ROS clock stood still), so after the IMU stopped no command came at all
    and the last policy command stayed on the flippers."""
    node, driver, client, key, stop = _start(tmp_path, [
        "-p", "imu_timeout:=0.3", "-p", "rate_hz:=20.0", "-p", "points_timeout:=30.0",
        "-p", "map_process:=false"])
    try:
        (imu_pub, odom_pub, cloud_pub, cert_pub), commands = _inputs(driver)
        assert driver.pump(30.0, until=lambda: imu_pub.get_subscription_count() > 0
                           and cert_pub.get_subscription_count() > 0 and len(commands) > 0)
        scan = points_to_cloud(flat_ground_scan(), Header(frame_id="laser"))
        state = {"imu": True}

        def inputs():
            odom = Odometry()
            odom.pose.pose.position.z = 0.092
            odom.pose.pose.orientation.w = 1.0
            odom_pub.publish(odom)
            if state["imu"]:
                imu = Imu()
                imu.orientation.y, imu.orientation.w = math.sin(-0.05), math.cos(-0.05)
                imu_pub.publish(imu)
            cloud_pub.publish(scan)

        cert_pub.publish(certificate_to_msg(issue_certificate(
            key, OMEGA, candidate_id="c", now=node._now(), validity_s=60.0, model_id="m")))
        assert driver.pump(30.0, inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
        assert set_param(driver, client, "use_sim_time", True).successful
        if stopped_clock:                       # one /clock message, then none
            clock_pub = driver.node.create_publisher(Clock, "/clock", 10)
            driver.pump(1.0, lambda: clock_pub.publish(Clock(clock=Time(sec=1000))),
                        until=lambda: node._now() == 1000.0)
        assert driver.pump(30.0, inputs, until=lambda: commands[-1][2] == pytest.approx(-0.2))
        state["imu"] = False
        assert driver.pump(30.0, inputs, until=lambda: commands[-1] == SAFE)
        # and the watchdog goes on sending without any IMU
        n = len(commands)
        assert driver.pump(30.0, inputs, until=lambda: len(commands) >= n + 10)
        assert commands[-1] == SAFE
    finally:
        stop()


def test_a_certificate_is_refused_after_a_restart_with_a_nonce_file(tmp_path):
    from creps_ros.nodes.flipper_controller import FlipperController

    key_path = generate_key_file(tmp_path / "gate.key")
    nonces = tmp_path / "nonces.json"
    wire = issue_certificate(load_key(key_path), [0.0, 3.0, 0.5, 0.0, 0.0, 0.0], candidate_id="c",
                 now=time.time(), validity_s=600.0, model_id="m")
    results = []
    for _ in range(2):  # the same certificate, offered to the node and to its restart
        ctx = Context()
        rclpy.init(context=ctx, domain_id=next_domain_id(), args=[
            "--ros-args", "--params-file", "config/flipper_controller.yaml",
            "-p", f"key_file:={key_path}", "-p", f"nonce_file:={nonces}",
            "-p", "map_process:=false"])
        node = FlipperController(context=ctx)
        try:
            results.append(node.loop.offer_certificate(wire, node._now()))
        finally:
            node.destroy_node()
            rclpy.shutdown(context=ctx)
    assert results[0][0] and not results[1][0], results
    assert "replay" in results[1][1] or "nonce" in results[1][1], results
