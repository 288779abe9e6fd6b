"""Fixtures shared by the node tests."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context

from creps_ros.safety.certificate import generate_key_file, load_key
from test.nodes.harness import RosDriver, next_domain_id, spin_in_background, stop_background


@pytest.fixture
def controller(tmp_path):
    """A FlipperController in this process (imu remapped to ``imu_data``), its main thread
    spinning in a background thread as run_node would, and a driver on the same domain."""
    from creps_ros.nodes.flipper_controller import FlipperController

    domain = next_domain_id()
    key_path = generate_key_file(tmp_path / "gate.key")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, args=[
        "--ros-args", "--params-file", "config/flipper_controller.yaml",
        "-p", f"key_file:={key_path}", "-p", "imu_timeout:=0.3", "-p", "rate_hz:=20.0",
        "-p", "points_timeout:=30.0", "-r", "imu:=imu_data"])
    node = FlipperController(context=ctx)
    executor, main_thread = spin_in_background(node, ctx)
    driver = RosDriver(domain)
    yield node, driver, load_key(key_path)
    driver.close()
    stop_background(executor, main_thread, node, ctx)
