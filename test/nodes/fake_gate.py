"""The safety gate's ``evaluate`` action served from a test's own node, with the graph's
key: for tests of the learner that judge candidates themselves (no cautious simulator)."""

from __future__ import annotations

from collections.abc import Callable

from creps_ros_interfaces.action import EvaluateCandidate
from rclpy.action import ActionServer
from rclpy.node import Node

from creps_ros.nodes.safety_messages import (
    candidate_from_msg,
    certificate_to_msg,
    evaluation_result,
)
from creps_ros.safety.certificate import issue_certificate
from creps_ros.safety.gate import Evaluation, GateVerdict, parse_candidate, signed_verdict


class FakeGateServer:
    """Answers every goal with ``answer(candidate_id, omega)`` (default: safe, with a
    certificate valid for ``validity_s``), signed with ``key``; then calls
    ``on_answer(candidate_id, omega, verdict)`` (e.g. to report it active as the
    controller would). ``cert_pub``: also publish the certificate there."""

    def __init__(self, node: Node, key: bytes,
                 answer: Callable[[str, list[float]], GateVerdict] | None = None,
                 on_answer: Callable[[str, list[float], GateVerdict], None] | None = None,
                 validity_s: float = 600.0, cert_pub=None) -> None:
        self.node, self.key, self.validity_s = node, key, validity_s
        self.answer = answer or self.safe
        self.on_answer = on_answer
        self.cert_pub = cert_pub
        self.candidates: list[tuple[str, list[float]]] = []
        self.server = ActionServer(node, EvaluateCandidate, "safety_gate/evaluate",
                                   self._execute)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def safe(self, cid: str, omega: list[float]) -> GateVerdict:
        cert = issue_certificate(self.key, omega, candidate_id=cid, now=self.now(),
                                 validity_s=self.validity_s, model_id="test")
        return GateVerdict(cid, "safe", "safe", tuple(omega),
                           Evaluation(True, 1.0, (1.0, 1.0)), 0.1, cert)

    def _execute(self, goal_handle) -> EvaluateCandidate.Result:
        cid, omega = parse_candidate(candidate_from_msg(goal_handle.request.candidate),
                                     self.key)   # the learner signs with the key
        omega = [float(w) for w in omega]
        self.candidates.append((cid, omega))
        verdict = signed_verdict(self.answer(cid, omega), self.key)
        if verdict.certificate is not None and self.cert_pub is not None:
            self.cert_pub.publish(certificate_to_msg(verdict.certificate))
        if self.on_answer is not None:
            self.on_answer(cid, omega, verdict)
        goal_handle.succeed()
        return evaluation_result(verdict)
