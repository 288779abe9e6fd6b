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
        assert live == {"max_tries", "verdict_timeout", "activation_timeout", "speed",
                        "duration", "reset_settle_time", "min_update_episodes",
                        "max_safe_pose_time",
                        "sim_iterations", "sim_workers", "sim_obstacle", "clear_distance",
                        "clear_settle_time", "clear_steady_pitch", "clear_steady_flipper",
                        "clear_steady_speed"}
        assert node.set_parameters([Parameter("max_tries", value=3)])[0].successful
        assert node.p["max_tries"] == 3
        # the clear stop is read when an episode starts
        assert node.set_parameters([Parameter("clear_distance", value=2.5)])[0].successful
        assert node._clear_rule().distance == 2.5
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
