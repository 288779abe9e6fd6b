"""The launch file (launch_scripts/creps.launch.py) built with stand-ins for ROS's
``launch`` and ``launch_ros`` modules (not in the pip environment): the stand-ins only
record what the file declares and creates, the file's own logic runs as on a ROS install.
Every node, executable, parameter file and argument is checked."""

from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

from creps_ros.common.yaml_config import node_parameters, read_yaml
from test.nodes.harness import REPO


class _Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context: dict) -> str:
        return context[self.name]


@pytest.fixture
def launch_file(monkeypatch):
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda entities: list(entities)
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = _Recorded
    actions.OpaqueFunction = lambda function: function
    substitutions = types.ModuleType("launch.substitutions")
    substitutions.LaunchConfiguration = _LaunchConfiguration
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Recorded
    for name, mod in {"launch": launch, "launch.actions": actions,
                      "launch.substitutions": substitutions, "launch_ros": launch_ros,
                      "launch_ros.actions": ros_actions}.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location(
        "creps_launch_file", REPO / "launch_scripts" / "creps.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _build(module, **args: str) -> list[_Recorded]:
    entities = module.generate_launch_description()
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities
                if isinstance(e, _Recorded)}
    assert set(declared) == {"profile", "key_file", "run_dir", "namespace", "params_file",
                             "use_sim_time"}
    assert all(e.kwargs["description"] for e in entities if isinstance(e, _Recorded))
    (nodes_of,) = [e for e in entities if callable(e)]
    return nodes_of(dict(declared, **args))


def _console_scripts() -> set[str]:
    return set(re.findall(r'"(\w+) = creps_ros\.', (REPO / "setup.py").read_text()))


def test_the_rover_profile_refuses_to_start_without_a_key(launch_file, tmp_path):
    """Was: it generated ./creps_run/gate.key wherever it was started."""
    with pytest.raises(RuntimeError, match="profile rover needs key_file"):
        _build(launch_file, run_dir=str(tmp_path / "run"))
    assert not (tmp_path / "run" / "gate.key").exists()


def test_the_rover_profile_in_a_namespace_with_a_params_file(launch_file, tmp_path):
    key = tmp_path / "gate.key"
    key.write_text("x")
    mine = tmp_path / "mine.yaml"
    mine.write_text("/**/flipper_controller:\n  ros__parameters:\n    rate_hz: 40.0\n")
    nodes = _build(launch_file, key_file=str(key), namespace="robot2",
                   params_file=str(mine), run_dir=str(tmp_path / "run"))
    names = [n.kwargs["name"] for n in nodes]
    assert names == ["flipper_controller", "safety_gate", "learner"]
    for n in nodes:
        kw = n.kwargs
        assert kw["package"] == "creps_ros" and kw["executable"] == kw["name"]
        assert kw["executable"] in _console_scripts()
        assert kw["namespace"] == "robot2"
        *files, overrides = kw["parameters"]
        assert Path(files[0]).name == f"{kw['name']}.yaml" and Path(files[0]).is_file()
        node_parameters(read_yaml(files[0]), kw["name"], files[0])   # its section is there
        assert files[1:] == [str(mine)]
        assert overrides["key_file"] == str(key) and overrides["use_sim_time"] is False
    learner = nodes[2].kwargs["parameters"][-1]
    assert learner["state_dir"] == str(tmp_path / "run" / "learner_state")
    # persisted by default: a certificate captured before a controller restart stays
    # refused after it (was: nonce_file "" in the shipped graph)
    controller = nodes[0].kwargs["parameters"][-1]
    assert controller["nonce_file"] == str(tmp_path / "run" / "controller_nonces.json")


def test_the_demo_profile_generates_its_key_and_runs_on_sim_time(launch_file, tmp_path):
    nodes = _build(launch_file, profile="demo", run_dir=str(tmp_path / "run"))
    by_name = {n.kwargs["name"]: n.kwargs["parameters"][-1] for n in nodes}
    assert list(by_name) == ["sim_rover", "flipper_controller", "safety_gate", "learner"]
    assert (tmp_path / "run" / "gate.key").is_file()
    assert by_name["sim_rover"]["use_sim_time"] is False
    assert all(by_name[n]["use_sim_time"] is True for n in list(by_name)[1:])
    # relative: in a namespace the learner calls its own rover's reset
    assert by_name["learner"]["reset_service"] == "sim_rover/reset"
    wall = _build(launch_file, profile="demo", run_dir=str(tmp_path / "run"),
                  use_sim_time="false")
    assert all(n.kwargs["parameters"][-1]["use_sim_time"] is False for n in wall)


@pytest.mark.parametrize("args, match", [
    ({"use_sim_time": "yes"}, "use_sim_time must be true or false"),
    ({"params_file": "/nonexistent.yaml"}, "does not exist"),
])
def test_a_bad_launch_argument_is_refused(launch_file, tmp_path, args, match):
    key = tmp_path / "gate.key"
    key.write_text("x")
    with pytest.raises(RuntimeError, match=match):
        _build(launch_file, key_file=str(key), run_dir=str(tmp_path / "run"), **args)
