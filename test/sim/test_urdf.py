"""The shipped URDF is the simulator's rover: generated from config/sim.yaml, loadable by
a URDF parser (PyBullet's), with sim_rover's joint names, axes and limits and the laser at
the simulator's mount."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest
import yaml
from pybullet_utils.bullet_client import BulletClient

from creps_ros.sim.config import load_config
from creps_ros.sim.quiet import c_stdout_redirected
from creps_ros.sim.rover import FLIPPER_JOINTS
from creps_ros.sim.urdf import flipper_link, main, rover_urdf
from test.nodes.harness import REPO

SHIPPED = REPO / "urdf" / "creps_rover.urdf"


def test_the_shipped_urdf_is_generated_from_the_simulator_s_config(tmp_path):
    assert SHIPPED.read_text() == rover_urdf(load_config()), (
        "regenerate: python -m creps_ros.sim.urdf --out urdf/creps_rover.urdf")
    assert main(["--out", str(tmp_path / "r.urdf")]) == 0
    assert (tmp_path / "r.urdf").read_text() == SHIPPED.read_text()


def test_joints_are_sim_rover_s_with_the_simulator_s_axes_limits_and_mount():
    cfg = load_config()
    node = yaml.safe_load((REPO / "config" / "sim_rover.yaml").read_text())
    names = node["/**/sim_rover"]["ros__parameters"]["joint_names"]
    assert tuple(names) == FLIPPER_JOINTS
    robot = ET.fromstring(SHIPPED.read_text())
    joints = {j.get("name"): j for j in robot.iter("joint")}
    assert set(joints) == {*names, "laser_joint"}
    laser = joints["laser_joint"]
    assert (laser.get("type"), laser.find("parent").get("link"),
            laser.find("child").get("link")) == ("fixed", "base_link", "laser")
    assert [float(v) for v in laser.find("origin").get("xyz").split()] == list(
        cfg.perception.laser_mount)
    for k, name in enumerate(names):
        j = joints[name]
        assert j.get("type") == "revolute" and j.find("child").get("link") == flipper_link(name)
        limit = j.find("limit")
        assert (float(limit.get("lower")), float(limit.get("upper"))) == pytest.approx(
            cfg.rover.flipper_limits, abs=1e-12)
        x, y, z = (float(v) for v in j.find("origin").get("xyz").split())
        assert (x, abs(y), z) == (cfg.rover.axis_x if k < 2 else -cfg.rover.axis_x,
                                  cfg.rover.flipper_y, 0.0)
        assert (y > 0) == ("left" in name)


@pytest.mark.parametrize("angle", [0.5, -0.5])
def test_a_positive_angle_lifts_every_flipper_tip_in_a_urdf_parser(tmp_path, angle):
    """PyBullet parses the file; a positive joint angle raises the tips front and rear, as
    the simulator's flippers do (its axis convention)."""
    path = tmp_path / "rover.urdf"
    path.write_text(SHIPPED.read_text())
    with c_stdout_redirected():
        client = BulletClient(connection_mode=pb.DIRECT)
    try:
        body = client.loadURDF(str(path), useFixedBase=True)
        names = [client.getJointInfo(body, i)[1].decode() for i in range(
            client.getNumJoints(body))]
        assert set(names) == {*FLIPPER_JOINTS, "laser_joint"}
        length = load_config().rover.flipper_length
        for i, name in enumerate(names):
            if name == "laser_joint":
                continue
            client.resetJointState(body, i, angle)
            pos, quat = client.getLinkState(body, i, computeForwardKinematics=True)[4:6]
            rot = np.array(client.getMatrixFromQuaternion(quat)).reshape(3, 3)
            tip = np.asarray(pos) + rot @ [length, 0.0, 0.0]
            assert tip[2] == pytest.approx(length * math.sin(angle), abs=1e-6), name
            assert abs(tip[0]) > load_config().rover.axis_x    # points away from the body
    finally:
        client.disconnect()
