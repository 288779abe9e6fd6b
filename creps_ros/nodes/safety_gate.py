"""safety_gate: certifies candidate flipper policies in the cautious simulator.

Subscribes ``~/candidates`` (creps_ros_interfaces/PolicyCandidate, signed by the
learner with the shared ``key_file``: :mod:`creps_ros.safety.signing`). Publishes one
``~/verdicts`` (creps_ros_interfaces/GateVerdict) per candidate: status safe, unsafe or
rejected with its reason, omega, reward, constraints, failing variant, event, margins,
the time taken and the gate's ``mac`` over (id, status); for a safe one, the signed
certificate on ``certified_policy`` (creps_ros_interfaces/Certificate), published right
after the verdict, that the flipper controller accepts and the learner pairs with the
verdict by candidate id (GateVerdict has no certificate field); and the gate's own
status on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

The cautious evaluation (all variants, in a process pool) runs on a worker
thread with a bounded queue, so the node answers and reports while it works.
A candidate that cannot be read (an id over 128 characters, an omega that is not 6
finite numbers: :func:`creps_ros.safety.gate.parse_candidate`) gets a
``rejected`` verdict like any other, and so does one that is unsigned, signed with
another key or changed after signing ("unauthenticated candidate: ..."), or whose id
was submitted before ("replayed candidate"); rejected candidates are logged at most
once per ``REJECTED_LOG_PERIOD``.
"""

from __future__ import annotations

from collections import deque

from creps_ros_interfaces.msg import Certificate as CertificateMsg
from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
from creps_ros_interfaces.msg import PolicyCandidate
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import (
    candidate_from_msg,
    certificate_to_msg,
    verdict_to_msg,
)
from creps_ros.safety import gate as gate_logic
from creps_ros.safety.certificate import KeyFileError, load_key
from creps_ros.safety.gate import SafetyGate

PARAMS = [
    ParamSpec("key_file", "", "HMAC key shared with the flipper controller and the learner "
              "(mode 0600): candidates must be signed with it; verdicts and certificates "
              "are signed with it",
              read_only=True),
    ParamSpec("sim_config", "", "simulator YAML (empty: the package's config/sim.yaml)",
              read_only=True),
    ParamSpec("obstacle", "pallet", "obstacle preset the policies are certified on",
              read_only=True),
    ParamSpec("workers", 2, "processes evaluating variants in parallel", 1, 64,
              read_only=True),
    ParamSpec("executor", "process", "serial | process | ray", read_only=True),
    ParamSpec("ray_address", "", "existing Ray cluster to use (executor ray); empty: local",
              read_only=True),
    ParamSpec("max_queue", 8, "candidates waiting beyond this are rejected at once", 1, 1000,
              read_only=True),
    ParamSpec("certificate_validity", 120.0, "certificates expire this long after issue [s]",
              1.0, 3600.0, read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of /diagnostics status [s]", 0.1, 60.0,
              read_only=True),
    ParamSpec("seed", 0, "episode seed of the cautious rollouts", 0, 2**31 - 1,
              read_only=True),
]

#: history depth of the candidate subscription and the verdict publisher: a burst of this
#: many candidates is received whole and every one answered (at depth 50, 600 candidates
#: sent at once got ~55 verdicts)
BURST_DEPTH = 1000

#: at most one log line per this many seconds about rejected candidates [s] (each still
#: gets its verdict on ~/verdicts)
REJECTED_LOG_PERIOD = 5.0

class SafetyGateNode(Node):
    def __init__(self) -> None:
        super().__init__("safety_gate")
        p = declare(self, PARAMS)
        if not p["key_file"]:
            raise ValueError("parameter key_file is required")
        key = self._key = load_key(p["key_file"])
        from creps_ros.safety.evaluator import CautiousEvaluator

        self.evaluator = CautiousEvaluator(
            config_path=p["sim_config"] or None, obstacle=p["obstacle"],
            executor=p["executor"], workers=p["workers"],
            ray_address=p["ray_address"] or None, seed=p["seed"])
        # every candidate must get its verdict, so a burst must fit in the history of both
        # (beyond max_queue the gate answers "queue full" at once, which is cheap)
        reliable = QoSProfile(depth=BURST_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.verdict_pub = self.create_publisher(GateVerdictMsg, "~/verdicts", reliable)
        self.cert_pub = self.create_publisher(CertificateMsg, "certified_policy", reliable)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pending: deque[gate_logic.GateVerdict] = deque()  # appended by the worker thread
        self.gate = SafetyGate(
            self.evaluator.evaluate, key, model_id=self.evaluator.model_id,
            clock=lambda: self.get_clock().now().nanoseconds * 1e-9,
            validity_s=p["certificate_validity"], max_queue=p["max_queue"],
            on_verdict=self._pending.append)
        self.counts = {"safe": 0, "unsafe": 0, "rejected": 0}
        self.create_subscription(PolicyCandidate, "~/candidates", self.candidate_callback,
                                 reliable)
        # verdicts come from the worker thread; publish them from the executor. Both timers
        # on the steady clock: with use_sim_time a simulated clock may stand still (sim_rover's
        # lock-step holds it between episodes) and verdicts must still go out
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self.flush_verdicts, clock=steady)
        self.create_timer(p["diagnostics_period"], self.diagnostics_callback, clock=steady)
        self.get_logger().info(
            f"safety gate up: model {self.evaluator.model_id}, {self.evaluator.n_variants} "
            f"variants, {p['executor']} executor with {p['workers']} workers")

    def candidate_callback(self, msg: PolicyCandidate) -> None:
        self.gate.submit(candidate_from_msg(msg))

    def flush_verdicts(self) -> None:
        while self._pending:
            v = self._pending.popleft()
            self.counts[v.status] += 1
            self.verdict_pub.publish(verdict_to_msg(v))
            if v.certificate is not None:
                self.cert_pub.publish(certificate_to_msg(v.certificate))
            text = f"candidate {v.candidate_id}: {v.status} ({v.reason}) in {v.seconds:.2f} s"
            if v.status == "safe":  # (rclpy forbids one call site with two severities)
                self.get_logger().info(text)
            elif v.status == "unsafe":
                self.get_logger().warning(text)
            else:                   # malformed, unsigned, replayed, queue full: anyone
                                    # can send many
                self.get_logger().warning(text, throttle_duration_sec=REJECTED_LOG_PERIOD)

    def diagnostics_callback(self) -> None:
        busy = self.gate.busy_with
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK, name="safety_gate", hardware_id="cautious_simulator",
            message=f"evaluating {busy}" if busy else "idle",
            values=[KeyValue(key="queue_length", value=str(self.gate.queue_length)),
                    *[KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def destroy_node(self) -> None:
        self.gate.close()
        self.evaluator.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(SafetyGateNode, "safety_gate", args,
                    (ValueError, KeyFileError, FileNotFoundError), specs=PARAMS,
                    summary=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    raise SystemExit(main())
