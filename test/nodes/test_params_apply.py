"""Every parameter is either refused on a running node (read-only) or applied when set."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from creps_ros.nodes.params import ParamSpec, declare
from test.nodes.harness import next_domain_id


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id())
    yield ctx
    rclpy.shutdown(context=ctx)


def test_the_values_follow_every_accepted_change_and_read_only_ones_are_refused(context):
    node = rclpy.create_node("params_probe", context=context)
    try:
        p = declare(node, [ParamSpec("rate", 10.0, "a live value", 1.0, 100.0),
                           ParamSpec("size", 3, "fixed at start-up", read_only=True)])
        assert node.set_parameters([Parameter("rate", value=25.0)])[0].successful
        assert p["rate"] == 25.0
        out_of_range = node.set_parameters([Parameter("rate", value=1000.0)])[0]
        assert not out_of_range.successful and p["rate"] == 25.0
        refused = node.set_parameters([Parameter("size", value=4)])[0]
        assert not refused.successful and p["size"] == 3
    finally:
        node.destroy_node()


def test_sim_rover_applies_its_sensor_rates_and_refuses_its_model(context):
    from creps_ros.nodes.sim_rover import PARAMS, SimRover

    node = SimRover(context=context)
    try:
        live = {s.name for s in PARAMS if not s.read_only}
        assert live == {"scan_rate", "imu_rate"}  # read where they are used, every step
        assert node.set_parameters([Parameter("scan_rate", value=5.0)])[0].successful
        assert node.p["scan_rate"] == 5.0
        for name, value in (("max_speed", 2.0), ("real_time_factor", 2.0),
                            ("command_timeout", 1.0), ("joint_names", ["a", "b", "c", "d"])):
            assert not node.set_parameters([Parameter(name, value=value)])[0].successful, name
        assert node.robot.max_speed == 1.0
    finally:
        node.destroy_node()


def test_bag_record_applies_only_what_it_reads_per_topic():
    from creps_ros.nodes.bag_record import PARAMS

    # the writer and the timers are made at start-up; the QoS depth is read for each new
    # topic from the node's live values
    assert {s.name for s in PARAMS if not s.read_only} == {"qos_depth"}


def test_the_gate_builds_everything_at_start_up_so_every_parameter_is_read_only():
    from creps_ros.nodes.safety_gate import PARAMS

    assert all(s.read_only for s in PARAMS)


def test_the_learner_reads_its_live_parameters_where_it_uses_them(tmp_path):
    from creps_ros.nodes.learner import PARAMS, LearnerNode
    from creps_ros.safety.certificate import generate_key_file

    key = generate_key_file(tmp_path / "k.key")
    rclpy_args = ["--ros-args", "-p", f"state_dir:={tmp_path / 'state'}", "-p",
                  f"key_file:={key}"]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=rclpy_args)
    node = LearnerNode(context=ctx)
    try:
        live = {s.name for s in PARAMS if not s.read_only}
        assert live == {"max_tries", "verdict_timeout", "gate_silence_timeout",
                        "activation_timeout", "speed",
                        "duration", "reset_settle_time", "min_update_episodes",
                        "max_safe_pose_time",
                        "sim_iterations", "sim_workers", "sim_obstacle", "clear_distance",
                        "clear_settle_time", "clear_steady_pitch", "clear_steady_flipper",
                        "clear_steady_speed", "tick_timeout", "max_tick_gap"}
        assert node.set_parameters([Parameter("max_tries", value=3)])[0].successful
        assert node.p["max_tries"] == 3
        # the gate client reads its silence timeout at each wait
        assert node.set_parameters([Parameter("gate_silence_timeout", value=7.0)])[0].successful
        assert node.gate._silence() == 7.0
        # the clear stop is read when an episode starts
        assert node.set_parameters([Parameter("clear_distance", value=2.5)])[0].successful
        assert node._episode_settings().clear.distance == 2.5
        assert not node.set_parameters([Parameter("sim_samples", value=7)])[0].successful
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_a_string_parameter_with_choices_refuses_others() -> None:
    from creps_ros.nodes.params import ParamSpec

    spec = ParamSpec("world", "real", "what the robot is", choices=("real", "draw"))
    assert spec.check("draw") is None
    assert "must be one of ['real', 'draw']" in spec.check("moon")
    assert spec.descriptor().additional_constraints == "one of real, draw"


def _start(tmp_path, *ros_args: str) -> tuple[int, str]:
    """Start flipper_controller with its file and ``ros_args``; (exit code, its output)
    once it exits, or (None, output) if it still runs after 120 s (then stopped)."""
    import subprocess
    import sys

    from creps_ros.safety.certificate import generate_key_file
    from test.nodes.harness import REPO, node_env

    key = generate_key_file(tmp_path / "gate.key")
    proc = subprocess.Popen(
        [sys.executable, "-m", "creps_ros.nodes.flipper_controller", "--ros-args",
         "--params-file", str(REPO / "config" / "flipper_controller.yaml"),
         "-p", f"key_file:={key}", *ros_args],
        env=node_env(next_domain_id()), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:     # still running: it took the parameter
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
        return None, out
    return proc.returncode, out


@pytest.mark.parametrize("arg, message", [
    ("markers_rate_hz:=500.0", "parameter markers_rate_hz=500.0 refused: markers_rate_hz=500.0 "
                               "is above its maximum"),
    ("markers_rate:=2.0", "unknown parameter 'markers_rate' (did you mean 'markers_rate_hz'?)"),
    ("markers_rate_hz:=fast", "parameter markers_rate_hz='fast' refused"),
])
def test_a_wrong_parameter_stops_the_node_with_one_line(tmp_path, arg, message):
    """Was: a misspelt name was ignored, a value out of range or of the wrong type ended in
    a 24-line rclpy traceback."""
    code, out = _start(tmp_path, "-p", arg)
    lines = [line for line in out.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("flipper_controller: error:")]
    assert code == 1, out
    assert len(errors) == 1 and message in errors[0], out
    assert "Traceback" not in out, out


def test_an_integer_for_a_double_parameter_is_taken_as_the_number(context):
    """``markers_rate_hz: 2`` in YAML (or ``:=2``) is 2.0, not a type error."""
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=[
        "--ros-args", "-p", "rate:=2", "-p", "gains:=[0, 1]"])
    try:
        node = Node("widen", context=ctx)
        values = declare(node, [ParamSpec("rate", 5.0, "a rate", 0.0, 10.0),
                                ParamSpec("gains", (0.5, 0.5), "two gains")])
        assert values == {"rate": 2.0, "gains": [0.0, 1.0]}
        assert node.get_parameter("rate").value == 2.0
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
