"""Config YAML files and node parameter declarations do not drift apart."""

from __future__ import annotations

import importlib

import pytest
import yaml

from creps_ros.common.yaml_config import node_parameters
from test.nodes.harness import REPO

NODES = ["flipper_controller", "safety_gate", "learner", "sim_rover"]


@pytest.mark.parametrize("node", NODES)
def test_yaml_keys_are_declared_and_in_range(node):
    specs = {s.name: s for s in importlib.import_module(f"creps_ros.nodes.{node}").PARAMS}
    doc = yaml.safe_load((REPO / "config" / f"{node}.yaml").read_text())
    assert list(doc) == [f"/**/{node}"], "keyed for any namespace"
    values = node_parameters(doc, node)
    assert set(values) == set(specs), "YAML and declarations differ"
    for name, value in values.items():
        assert specs[name].check(value) is None, specs[name].check(value)
        assert type(value) is type(specs[name].default) or isinstance(
            specs[name].default, list | tuple), f"{name}: YAML type differs from declaration"
        assert specs[name].description


def test_parameter_docs_are_current():
    from creps_ros.nodes.param_docs import render

    assert (REPO / "docs" / "parameters.md").read_text() == render(), (
        "docs/parameters.md is stale: python -m creps_ros.nodes.param_docs > docs/parameters.md")


def test_a_namespaced_node_reads_its_parameter_file(tmp_path):
    """A second rover runs its nodes under a namespace with the same files: started with
    ``-r __ns:=/robot2`` and a copy of config/flipper_controller.yaml whose
    markers_rate_hz is 2.0 (default 5.0), the node reports 2.0 (was: the file's keys named
    the bare node, matched no namespaced node, and it ran on its defaults unwarned)."""
    from rcl_interfaces.srv import GetParameters

    from creps_ros.safety.certificate import generate_key_file
    from test.nodes.harness import NodeProcess, RosDriver, next_domain_id

    text = (REPO / "config" / "flipper_controller.yaml").read_text()
    assert "markers_rate_hz: 5.0" in text
    params = tmp_path / "flipper_controller.yaml"
    params.write_text(text.replace("markers_rate_hz: 5.0", "markers_rate_hz: 2.0", 1))
    key = generate_key_file(tmp_path / "gate.key")
    domain = next_domain_id()
    proc = NodeProcess("creps_ros.nodes.flipper_controller", domain, tmp_path, [
        "-r", "__ns:=/robot2", "--params-file", str(params), "-p", f"key_file:={key}"])
    ros = RosDriver(domain)
    try:
        client = ros.node.create_client(GetParameters,
                                        "/robot2/flipper_controller/get_parameters")
        assert ros.pump(90, until=client.service_is_ready), proc.log()
        future = client.call_async(GetParameters.Request(names=["markers_rate_hz"]))
        assert ros.pump(30, until=future.done), proc.log()
        assert future.result().values[0].double_value == 2.0
    finally:
        ros.close()
        proc.stop()


@pytest.mark.parametrize("node", NODES)
def test_help_prints_the_usage_and_every_parameter(node):
    """Was: --help said "key_file is required", or started the simulator."""
    import subprocess
    import sys

    specs = importlib.import_module(f"creps_ros.nodes.{node}").PARAMS
    out = subprocess.run([sys.executable, "-m", f"creps_ros.nodes.{node}", "--help"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"usage: {node} [--ros-args")
    for spec in specs:
        assert f"  {spec.name} = " in out.stdout, spec.name
