"""The gate answers while a simulated clock stands still (sim_rover's lock-step holds it
between episodes). Was: its verdict-flush timer ran on the ROS clock, so with use_sim_time
and a clock that does not advance no verdict ever went out and request_policy timed out."""

from __future__ import annotations

import time

import rclpy
from creps_ros_interfaces.msg import GateVerdict
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from creps_ros.safety.certificate import generate_key_file
from creps_ros.safety.gate import GateVerdict as Verdict
from test.nodes.harness import next_domain_id


def test_verdicts_go_out_while_the_simulated_clock_stands_still(tmp_path):
    from creps_ros.nodes.safety_gate import SafetyGateNode

    key = generate_key_file(tmp_path / "gate.key")
    ctx = rclpy.get_default_context()   # the gate node takes the default context
    rclpy.init(domain_id=next_domain_id(), args=[
        "--ros-args", "-p", f"key_file:={key}", "-p", "executor:=serial", "-p",
        "use_sim_time:=true"])
    gate = SafetyGateNode()
    peer = Node("peer", context=ctx)
    got: list = []
    peer.create_subscription(GateVerdict, "safety_gate/verdicts", got.append,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(gate)
    ex.add_node(peer)
    try:
        assert gate.get_clock().now().nanoseconds == 0     # no /clock: time stands at 0
        gate._pending.append(Verdict(candidate_id="c0", status="rejected", reason="test",
                                     omega=None, evaluation=None, seconds=0.0))
        end = time.monotonic() + 10.0
        while not got and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert [m.candidate_id for m in got] == ["c0"]
    finally:
        ex.shutdown()
        peer.destroy_node()
        gate.destroy_node()
        rclpy.shutdown(context=ctx)
