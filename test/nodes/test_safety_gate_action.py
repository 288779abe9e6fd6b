"""The safety gate's ``evaluate`` action, a real gate process (real cautious simulator)
and clients in the test: an unsigned goal is refused, concurrent goals each get one
verdict, the same candidate twice gets the same verdict and certificate, a queued goal
can be cancelled; and a learner whose gate is killed mid-goal gets its verdict from the
gate started after it.

In-process: the gate answers while a simulated clock stands still (sim_rover's lock-step
holds it between episodes; was: the verdict-flush timer ran on the ROS clock, so with
use_sim_time and a clock that does not advance no verdict ever went out)."""

from __future__ import annotations

import signal
import time

import rclpy
from action_msgs.msg import GoalStatus
from creps_ros_interfaces.action import EvaluateCandidate
from creps_ros_interfaces.msg import ActivePolicy, Certificate
from creps_ros_interfaces.srv import RequestPolicy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from creps_ros.nodes.safety_messages import candidate_to_msg, certificate_from_msg
from creps_ros.nodes.topic_messages import active_policy
from creps_ros.safety.certificate import CertificateVerifier, generate_key_file, load_key
from creps_ros.safety.gate import Evaluation
from creps_ros.safety.signing import sign_candidate
from test.nodes.harness import NodeProcess, RosDriver, next_domain_id

OMEGA = [0.0, 2.0, 0.3, 0.0, 0.0, 0.0]     # crosses the pallet in every variant


def goal(key: bytes, cid: str, omega=OMEGA) -> EvaluateCandidate.Goal:
    return EvaluateCandidate.Goal(candidate=candidate_to_msg(sign_candidate(key, cid, omega)))


def gate_process(domain: int, tmp_path, key_file, *extra: str) -> NodeProcess:
    return NodeProcess("creps_ros.nodes.safety_gate", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", "workers:=1", "-p", "executor:=serial",
        *extra])


class Goals:
    """Goals sent from the driver's node, their feedback and results."""

    def __init__(self, driver: RosDriver) -> None:
        self.driver = driver
        self.client = ActionClient(driver.node, EvaluateCandidate, "safety_gate/evaluate")
        self.feedback: dict[str, list] = {}

    def send(self, g: EvaluateCandidate.Goal, name: str):
        self.feedback[name] = []
        future = self.client.send_goal_async(
            g, feedback_callback=lambda m: self.feedback[name].append(m.feedback))
        assert self.driver.pump(60.0, until=future.done)
        return future.result()

    def result(self, handle, seconds: float = 120.0):
        future = handle.get_result_async()
        assert self.driver.pump(seconds, until=future.done)
        return future.result()


def test_goals_refused_judged_repeated_and_cancelled(tmp_path):
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    key = load_key(key_file)
    gate = gate_process(domain, tmp_path, key_file)
    driver = RosDriver(domain)
    goals = Goals(driver)
    try:
        assert goals.client.wait_for_server(timeout_sec=120.0), gate.log()
        unsigned = goals.send(goal(b"not the gate's key, 32 bytes long", "x"), "x")
        assert not unsigned.accepted                      # refused, no verdict, no memory
        first = goals.send(goal(key, "a"), "a")
        again = goals.send(goal(key, "a"), "a2")          # the same candidate, resent
        other = goals.send(goal(key, "b", [0, 3, 0.2, 0, 0, 0]), "b")
        queued = goals.send(goal(key, "c", [0.1, 2.0, 0.3, 0.0, 0.0, 0.0]), "c")
        assert all(h.accepted for h in (first, again, other, queued))
        cancel = queued.cancel_goal_async()               # behind a and b: still queued
        assert driver.pump(60.0, until=cancel.done)
        assert len(cancel.result().goals_canceling) == 1
        results = {n: goals.result(h) for n, h in
                   (("a", first), ("a2", again), ("b", other), ("c", queued))}
        assert results["c"].status == GoalStatus.STATUS_CANCELED
        assert results["c"].result.verdict.reason == "cancelled"
        assert not results["c"].result.has_certificate
        for name in ("a", "a2", "b"):
            verifier = CertificateVerifier(key)     # (one per certificate: a2's is a's)
            res = results[name]
            assert res.status == GoalStatus.STATUS_SUCCEEDED
            assert res.result.verdict.status == "safe" and res.result.has_certificate, \
                res.result.verdict.reason
            verifier.verify(certificate_from_msg(res.result.certificate), time.time())
            fb = goals.feedback[name]
            assert fb and all(f.variants_total == 8 for f in fb)
        # the resent candidate got the very verdict of the first: one evaluation
        assert results["a2"].result.certificate.nonce == results["a"].result.certificate.nonce
        assert goals.feedback["a"][-1].variants_done == 8
        assert any(f.queue_position > 0 for f in goals.feedback["b"])   # waited behind a
        assert gate.alive(), gate.log()
    finally:
        driver.close()
        gate.stop()
    log = gate.log_path.read_text()
    assert "goal refused: unauthenticated candidate" in log
    assert log.count("candidate a: safe") == 1                 # evaluated once


def test_a_learner_gets_its_verdict_from_a_gate_restarted_mid_goal(tmp_path):
    domain = next_domain_id()
    key_file = generate_key_file(tmp_path / "gate.key")
    key = load_key(key_file)
    for name in ("first", "second"):
        (tmp_path / name).mkdir()
    first = gate_process(domain, tmp_path / "first", key_file, "-p", "diagnostics_period:=0.1")
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key_file}", "-p", f"state_dir:={tmp_path / 'state'}",
        "-p", "max_tries:=1", "-p", "verdict_timeout:=300.0",
        "-p", "initial_std:=[0.001, 0.001, 0.001, 0.001, 0.001, 0.001]",   # ~OMEGA: safe
        "-p", "gate_silence_timeout:=5.0", "-p", "activation_timeout:=60.0"])
    driver = RosDriver(domain, "controller")
    node = driver.node
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
    active_pub = node.create_publisher(ActivePolicy, "flipper_controller/active_policy",
                                       latched)
    certified: list[Certificate] = []

    def activate(cert: Certificate) -> None:     # the controller, trusting the gate
        certified.append(cert)
        active_pub.publish(active_policy(cert.candidate_id, list(cert.omega), "m",
                                         time.time()))

    node.create_subscription(Certificate, "certified_policy", activate,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    busy: list[str] = []     # what the gate says it evaluates, on /diagnostics
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: busy.extend(
        s.message for s in m.status if s.message.startswith("evaluating")), 10)
    second = None
    try:
        client = node.create_client(RequestPolicy, "/learner/request_policy")
        assert client.wait_for_service(timeout_sec=120.0), learner.log()
        goals = ActionClient(node, EvaluateCandidate, "safety_gate/evaluate")
        assert goals.wait_for_server(timeout_sec=120.0), first.log()
        request = client.call_async(RequestPolicy.Request())
        # the first gate takes the learner's goal, then dies before it answers
        assert driver.pump(120.0, until=lambda: busy or certified), first.log()
        first.stop(signal.SIGKILL)
        assert not certified, "the first gate answered before it was killed"
        second = gate_process(domain, tmp_path / "second", key_file)
        assert driver.pump(300.0, until=request.done), learner.log()
        resp = request.result()
        assert resp.success, resp.message + learner.log()
        assert [c.candidate_id for c in certified] == [resp.candidate_id]
        assert f"candidate {resp.candidate_id}: safe" in second.log()
        CertificateVerifier(key).verify(certificate_from_msg(certified[0]), time.time())
    finally:
        driver.close()
        learner.stop()
        first.stop()
        if second is not None:
            second.stop()


def test_verdicts_go_out_while_the_simulated_clock_stands_still(tmp_path):
    from creps_ros.nodes.safety_gate import SafetyGateNode

    key_file = generate_key_file(tmp_path / "gate.key")
    key = load_key(key_file)
    ctx = rclpy.get_default_context()   # the gate node takes the default context
    rclpy.init(domain_id=next_domain_id(), args=[
        "--ros-args", "-p", f"key_file:={key_file}", "-p", "executor:=serial", "-p",
        "use_sim_time:=true"])
    gate = SafetyGateNode()
    # the node's wiring under test, not the simulator: an instant judgement
    gate.gate.evaluate = lambda omega, progress=None: Evaluation(True, 1.0, (1.0, 1.0))
    peer = Node("peer", context=ctx)
    client = ActionClient(peer, EvaluateCandidate, "safety_gate/evaluate")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(gate)
    ex.add_node(peer)

    def spin_until(done, seconds=30.0) -> bool:
        end = time.monotonic() + seconds
        while not done() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        return done()

    try:
        assert gate.get_clock().now().nanoseconds == 0     # no /clock: time stands at 0
        assert spin_until(client.server_is_ready)
        sent = client.send_goal_async(goal(key, "c0"))
        assert spin_until(sent.done) and sent.result().accepted
        result = sent.result().get_result_async()
        assert spin_until(result.done)
        assert result.result().result.verdict.status == "safe"
        assert gate.get_clock().now().nanoseconds == 0     # it never moved
    finally:
        ex.shutdown()
        peer.destroy_node()
        gate.destroy_node()
        rclpy.shutdown(context=ctx)
