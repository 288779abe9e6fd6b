"""ROS 2 launch file: ``ros2 launch creps_ros creps.launch.py profile:=rover|demo``.

The graph (nodes, parameter files, sim time) comes from ``creps_ros.bringup.graph``, the
same definition the pip-environment runner (``python -m creps_ros.bringup.runner``)
uses, so the two cannot drift apart. Arguments: ``profile`` (rover | demo),
``key_file`` (HMAC key shared by the safety gate and the flipper controller; the
demo generates one under ``run_dir`` when empty), ``run_dir`` (learner state).
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from creps_ros.bringup.graph import graph
from creps_ros.bringup.runner import prepare_key
from creps_ros.common.resources import share_directory


def _nodes(context):
    profile = LaunchConfiguration("profile").perform(context)
    run_dir = LaunchConfiguration("run_dir").perform(context)
    os.makedirs(run_dir, exist_ok=True)
    key = str(prepare_key(LaunchConfiguration("key_file").perform(context) or None,
                          __import__("pathlib").Path(run_dir)))
    config = share_directory() / "config"
    actions = []
    for spec in graph(profile):
        params = dict(spec.parameters)
        if spec.needs_key:
            params["key_file"] = key
        if spec.name == "learner":
            params["state_dir"] = os.path.join(run_dir, "learner_state")
        actions.append(Node(package="creps_ros", executable=spec.name, name=spec.name,
                            output="screen",
                            parameters=[str(config / spec.params_file), params]))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("profile", default_value="rover"),
        DeclareLaunchArgument("key_file", default_value=""),
        DeclareLaunchArgument("run_dir", default_value="creps_run"),
        OpaqueFunction(function=_nodes),
    ])
