"""ROS 2 launch file: ``ros2 launch creps_ros creps.launch.py profile:=rover key_file:=K``.

The graph (nodes, parameter files, sim time) comes from ``creps_ros.bringup.graph``, the
same definition the pip-environment runner (``python -m creps_ros.bringup.runner``)
uses, so the two cannot drift apart. Arguments:

* ``profile``: ``rover`` (the robot: controller, gate, learner) or ``demo`` (the same with
  the embedded simulated rover, on sim time);
* ``key_file``: the HMAC key shared by the safety gate, the controller and the learner.
  ``rover`` refuses to start without one (a robot never runs on a key nobody
  provisioned); ``demo`` generates one under ``run_dir`` when it is empty;
* ``run_dir``: the learner's state, the controller's accepted certificate nonces (a
  certificate captured before a restart stays refused after it) and the demo's
  generated key;
* ``namespace``: every node's namespace (e.g. ``robot2`` for a second rover; the
  package's parameter files are keyed ``/**/<node>`` and apply there too);
* ``params_file``: a parameter file of your own, applied on top of the package's
  ``config/<node>.yaml`` for every node (key it ``/**/<node>`` or ``/**``);
* ``use_sim_time``: ``true`` / ``false`` for every node but ``sim_rover`` (empty: the
  profile's, true for ``demo``).
"""

import os
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from creps_ros.bringup.graph import graph, run_parameters
from creps_ros.bringup.runner import prepare_key
from creps_ros.common.resources import share_directory

ARGUMENTS = {
    "profile": ("rover", "rover (controller, gate, learner) or demo (plus sim_rover)"),
    "key_file": ("", "HMAC key of the gate; required for rover, generated for demo"),
    "run_dir": ("creps_run", "learner state (and the demo's generated key)"),
    "namespace": ("", "namespace of every node, e.g. robot2"),
    "params_file": ("", "your parameter file, applied after the package's"),
    "use_sim_time": ("", "true or false for every node but sim_rover (empty: the "
                         "profile's)"),
}


def _flag(text: str, name: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise RuntimeError(f"{name} must be true or false, got {text!r}")
    return text.lower() == "true"


def _nodes(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    profile = arg["profile"]
    if profile == "rover" and not arg["key_file"]:
        raise RuntimeError("profile rover needs key_file:=<the gate's key> (chmod 600, the "
                           "same file for the gate, the controller and the learner): a "
                           "robot must not run on a key generated on the spot")
    if arg["params_file"] and not Path(arg["params_file"]).is_file():
        raise RuntimeError(f"params_file {arg['params_file']!r} does not exist")
    run_dir = Path(arg["run_dir"])
    os.makedirs(run_dir, exist_ok=True)
    key = str(prepare_key(arg["key_file"] or None, run_dir))
    config = share_directory() / "config"
    actions = []
    for spec in graph(profile):
        params = dict(spec.parameters)
        if arg["use_sim_time"] and spec.name != "sim_rover":
            params["use_sim_time"] = _flag(arg["use_sim_time"], "use_sim_time")
        if spec.needs_key:
            params["key_file"] = key
        params.update(run_parameters(run_dir).get(spec.name, {}))
        files = [str(config / spec.params_file)]
        if arg["params_file"]:
            files.append(arg["params_file"])
        actions.append(Node(package="creps_ros", executable=spec.name, name=spec.name,
                            namespace=arg["namespace"], output="screen",
                            parameters=[*files, params]))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
