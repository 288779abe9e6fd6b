"""``python -m creps_ros frames``: a bag's frames, cloud and robot model drawn as RViz would,
from a bag written here with the package's writer and read with the mcap reader."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from creps_ros.bag.qos import make_profile
from creps_ros.bag.writer import BagWriter
from creps_ros.cli.bag_frames import main, read_bag, render
from creps_ros.nodes.conversions import points_to_cloud, tf_message
from creps_ros.perception.frame_tree import mount_transform, odometry_transform
from creps_ros.sim.rover import FLIPPER_JOINTS
from test.nodes.harness import REPO

T0 = 1_000_000_000


def write_bag(path) -> None:
    """2 s of a rover driving at 0.5 m/s: /tf at 20 Hz, a flat-ground scan at 2 Hz, joint
    states, the mount latched on /tf_static."""
    bag = BagWriter(path)
    tf = bag.add_topic("/tf", "tf2_msgs/msg/TFMessage", [make_profile(depth=100)])
    static = bag.add_topic("/tf_static", "tf2_msgs/msg/TFMessage",
                           [make_profile(depth=1, durability=1)])
    points = bag.add_topic("/points", "sensor_msgs/msg/PointCloud2", [make_profile()])
    joints = bag.add_topic("/joint_states", "sensor_msgs/msg/JointState", [make_profile()])
    bag.write(static, serialize_message(tf_message([mount_transform([0.14, 0.0, 0.16])])), T0)
    ground = np.array([[x, y, -0.25] for x in np.linspace(0.3, 2.0, 12)
                       for y in np.linspace(-0.5, 0.5, 5)])
    for k in range(41):
        t = T0 + k * 50_000_000
        bag.write(tf, serialize_message(tf_message([odometry_transform(
            (0.025 * k, 0.0, 0.092), (0.0, 0.0, 0.0, 1.0), t)])), t)
        stamp = tf_message([odometry_transform((0, 0, 0), (0, 0, 0, 1), t)]).transforms[
            0].header.stamp
        bag.write(joints, serialize_message(JointState(
            header=Header(stamp=stamp), name=list(FLIPPER_JOINTS),
            position=[0.5, 0.5, 0.0, 0.0])), t)
        if k % 10 == 0:
            bag.write(points, serialize_message(points_to_cloud(ground, Header(
                stamp=stamp, frame_id="laser"))), t)
    bag.close()


def test_the_bag_s_frames_scans_and_model_are_drawn(tmp_path):
    write_bag(tmp_path / "bag")
    got = read_bag(tmp_path / "bag")
    assert len(got["/tf"]) == 41 and len(got["/tf_static"]) == 1
    summary = render(got, (REPO / "urdf" / "creps_rover.urdf").read_text(),
                     tmp_path / "frames.png", every=1.0)
    assert summary["frames"] == ["base_link", "laser", "odom"]
    assert summary["scans_drawn"] == 3 and summary["points_drawn"] > 0
    assert summary["seconds"] == pytest.approx(2.0)
    assert (tmp_path / "frames.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_command_writes_the_png(tmp_path, capsys):
    write_bag(tmp_path / "bag")
    assert main(["--bag", str(tmp_path / "bag"), "--out", str(tmp_path / "f.png")]) == 0
    assert "41 odom -> base_link transforms over 2.0 s" in capsys.readouterr().out
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_a_bag_without_transforms_is_an_error(tmp_path):
    bag = BagWriter(tmp_path / "empty")
    bag.add_topic("/points", "sensor_msgs/msg/PointCloud2", [make_profile()])
    bag.close()
    with pytest.raises(ValueError, match="no odom -> base_link"):
        render(read_bag(tmp_path / "empty"), "<robot name='r'/>", tmp_path / "x.png")
