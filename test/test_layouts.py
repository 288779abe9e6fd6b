"""The RViz and Foxglove layouts show the graph's topics in its frames, and the package
installs them with the rover's URDF."""

from __future__ import annotations

import ast
import json
from glob import glob

import yaml

from test.nodes.harness import REPO

#: what a user overlays: sim_rover's cloud and odometry, the controller's markers
TOPICS = {"/points", "/odom", "/flipper_controller/markers"}


def test_the_rviz_config_shows_tf_the_robot_model_and_the_topics_in_odom():
    rviz = yaml.safe_load((REPO / "config" / "creps_rover.rviz").read_text())
    manager = rviz["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "odom"
    displays = {d["Class"].rsplit("/", 1)[-1]: d for d in manager["Displays"]}
    assert {"TF", "RobotModel", "PointCloud2", "MarkerArray", "Odometry"} <= set(displays)
    topics = {d["Topic"]["Value"] for d in displays.values() if "Topic" in d}
    assert topics == TOPICS
    assert displays["RobotModel"]["Description Topic"]["Value"] == "/robot_description"
    # a best-effort subscription matches any publisher: no QoS mismatch hides a topic
    assert displays["PointCloud2"]["Topic"]["Reliability Policy"] == "Best Effort"


def test_the_foxglove_layout_is_one_3d_panel_with_the_same_topics_and_the_urdf():
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    panel = layout["configById"][layout["layout"]]
    assert layout["layout"].startswith("3D!")
    assert TOPICS <= set(panel["topics"])
    assert {"frame:odom", "frame:base_link", "frame:laser"} <= set(panel["transforms"])
    (urdf,) = [v for v in panel["layers"].values() if v["layerId"] == "foxglove.Urdf"]
    assert urdf["url"] == "package://creps_ros/urdf/creps_rover.urdf"
    assert (REPO / "urdf" / "creps_rover.urdf").is_file()
    assert (urdf["controlMode"], urdf["jointStatesTopic"]) == ("jointStates", "/joint_states")


def test_setup_installs_the_layouts_and_the_urdf(monkeypatch):
    """setup.py's data_files, evaluated as setup() would get them."""
    tree = ast.parse((REPO / "setup.py").read_text())
    (expr,) = [k.value for node in ast.walk(tree) if isinstance(node, ast.Call)
               for k in node.keywords if k.arg == "data_files"]
    monkeypatch.chdir(REPO)
    data_files = eval(compile(ast.Expression(expr), "setup.py", "eval"),
                      {"glob": glob, "PACKAGE": "creps_ros"})
    installed = {f"{dest}/{src.rsplit('/', 1)[-1]}" for dest, srcs in data_files
                 for src in srcs}
    assert {"share/creps_ros/config/creps_rover.rviz",
            "share/creps_ros/config/foxglove_layout.json",
            "share/creps_ros/urdf/creps_rover.urdf"} <= installed
    assert len(glob("urdf/*.urdf")) == 1
