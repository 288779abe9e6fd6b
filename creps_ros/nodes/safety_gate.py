"""safety_gate: certifies candidate flipper policies in the cautious simulator.

Serves the action ``~/evaluate`` (creps_ros_interfaces/EvaluateCandidate): the goal is a
candidate signed by the learner with the shared ``key_file``
(:mod:`creps_ros.safety.signing`), the feedback its place in the queue and the variant
rollouts judged so far, the result its verdict (creps_ros_interfaces/GateVerdict: status
safe, unsafe or rejected with its reason, omega, reward, constraints, failing variant,
event, margins, the time taken and the gate's ``mac`` over (id, status)) with, for a
safe one, the signed certificate. Publishes every verdict it makes on ``~/verdicts``
(for recorders and monitors; nobody needs to listen), every certificate on
``certified_policy`` (creps_ros_interfaces/Certificate), which the flipper controller
accepts, and the gate's status on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

A goal that is not a candidate signed with the key (unsigned, another key, changed after
signing, unreadable) is refused when it arrives: it costs one MAC check and holds no
memory. Every accepted goal gets one verdict; beyond ``max_queue`` waiting candidates
the verdict is ``rejected`` ("queue full") at once. The same candidate sent again gets
the verdict it got (a learner retrying after a lost answer). A goal still queued can be
cancelled; one being evaluated cannot (its verdict comes within the evaluation's time).
The evaluation (all variants, in a process pool) runs on a worker thread
(:class:`creps_ros.safety.gate.SafetyGate`), so the node answers and reports while it
works.
"""

from __future__ import annotations

from collections import deque

from creps_ros_interfaces.action import EvaluateCandidate
from creps_ros_interfaces.msg import Certificate as CertificateMsg
from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from creps_ros.nodes.params import ParamSpec, declare
from creps_ros.nodes.runtime import run_node
from creps_ros.nodes.safety_messages import (
    candidate_from_msg,
    certificate_to_msg,
    evaluation_result,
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

#: history depth of the verdict and certificate topics (a log: the answers go in the
#: action's results)
TOPIC_DEPTH = 50
#: history depth of the action's goal requests: a burst of this many goals waits to be
#: read instead of being lost (a lost one is sent again, later and later:
#: :func:`~creps_ros.nodes.gate_client.goal_response_timeout`). It bounds what the
#: middleware holds by count, so goals of hostile size cost at most this many times
#: their size (measured by the fault campaign's "hostile goal memory" case)
GOAL_REQUEST_DEPTH = 100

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
        reliable = QoSProfile(depth=TOPIC_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        self.verdict_pub = self.create_publisher(GateVerdictMsg, "~/verdicts", reliable)
        self.cert_pub = self.create_publisher(CertificateMsg, "certified_policy", reliable)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # from the worker thread; the executor's thread takes them (timer below)
        self._made: deque[gate_logic.GateVerdict] = deque()
        self._answers: deque[tuple[ServerGoalHandle, gate_logic.GateVerdict]] = deque()
        self._feedback: deque[tuple[ServerGoalHandle, tuple[int, int, int]]] = deque()
        self._results: dict[bytes, gate_logic.GateVerdict] = {}   # goal id -> its verdict
        self._jobs: dict[bytes, tuple] = {}      # goal id -> (job, reply) while queued
        self.gate = SafetyGate(
            self.evaluator.evaluate, key, model_id=self.evaluator.model_id,
            clock=lambda: self.get_clock().now().nanoseconds * 1e-9,
            validity_s=p["certificate_validity"], max_queue=p["max_queue"],
            on_verdict=self._made.append, rollouts=self.evaluator.n_rollouts)
        self.counts = {"safe": 0, "unsafe": 0, "rejected": 0, "refused goals": 0}
        self.action = ActionServer(
            self, EvaluateCandidate, "~/evaluate", self.execute_goal,
            goal_callback=self.goal_callback, handle_accepted_callback=self.accept_goal,
            cancel_callback=self.cancel_goal,
            goal_service_qos_profile=QoSProfile(depth=GOAL_REQUEST_DEPTH,
                                                reliability=ReliabilityPolicy.RELIABLE))
        # answers come from the worker thread; send them from the executor. Both timers
        # on the steady clock: with use_sim_time a simulated clock may stand still (sim_rover's
        # lock-step holds it between episodes) and verdicts must still go out
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self.flush, clock=steady)
        self.create_timer(p["diagnostics_period"], self.diagnostics_callback, clock=steady)
        self.get_logger().info(
            f"safety gate up: model {self.evaluator.model_id}, {self.evaluator.n_variants} "
            f"variants, {p['executor']} executor with {p['workers']} workers")

    # ------------------------------------------------------------ the action

    def goal_callback(self, goal: EvaluateCandidate.Goal) -> GoalResponse:
        """Only a candidate signed with the key is accepted (the check is one MAC)."""
        refusal = self.gate.authenticate(candidate_from_msg(goal.candidate))
        if refusal is None:
            return GoalResponse.ACCEPT
        self.counts["refused goals"] += 1
        self.get_logger().warning(f"goal refused: {refusal.reason}",
                                  throttle_duration_sec=REJECTED_LOG_PERIOD)
        return GoalResponse.REJECT

    def accept_goal(self, goal_handle: ServerGoalHandle) -> None:
        """Queue an accepted goal's candidate; its verdict ends it (:meth:`flush`)."""
        key = bytes(goal_handle.goal_id.uuid)

        def reply(verdict: gate_logic.GateVerdict) -> None:
            self._answers.append((goal_handle, verdict))

        def progress(position: int, done: int, total: int) -> None:
            self._feedback.append((goal_handle, (position, done, total)))

        job = self.gate.submit(candidate_from_msg(goal_handle.request.candidate), reply,
                               progress)
        if job is not None:
            self._jobs[key] = (job, reply)

    def cancel_goal(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        """A goal still queued is withdrawn (its result: rejected, "cancelled"); one being
        evaluated goes on."""
        key = bytes(goal_handle.goal_id.uuid)
        job, reply = self._jobs.get(key, (None, None))
        if job is None or not self.gate.withdraw(job, reply):
            return CancelResponse.REJECT
        cid = job.candidate_id
        self._answers.append((goal_handle, gate_logic.signed_verdict(gate_logic.GateVerdict(
            cid, gate_logic.VerdictStatus.REJECTED, "cancelled", tuple(job.omega), None,
            0.0), self._key)))
        return CancelResponse.ACCEPT

    def execute_goal(self, goal_handle: ServerGoalHandle) -> EvaluateCandidate.Result:
        """Runs once the verdict is there (:meth:`flush`): ends the goal with it."""
        verdict = self._results.pop(bytes(goal_handle.goal_id.uuid))
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.succeed()
        return evaluation_result(verdict)

    # ------------------------------------------------------------ from the worker

    def flush(self) -> None:
        """Publish the verdicts made, send feedback, and end the goals answered."""
        while self._made:
            self._publish(self._made.popleft())
        while self._feedback:
            goal_handle, (position, done, total) = self._feedback.popleft()
            if goal_handle.is_active:
                goal_handle.publish_feedback(EvaluateCandidate.Feedback(
                    queue_position=position, variants_done=done, variants_total=total))
        while self._answers:
            goal_handle, verdict = self._answers.popleft()
            key = bytes(goal_handle.goal_id.uuid)
            self._jobs.pop(key, None)
            self._results[key] = verdict
            goal_handle.execute()

    def _publish(self, v: gate_logic.GateVerdict) -> None:
        self.counts[v.status] += 1
        self.verdict_pub.publish(verdict_to_msg(v))
        if v.certificate is not None:
            self.cert_pub.publish(certificate_to_msg(v.certificate))
        text = f"candidate {v.candidate_id}: {v.status} ({v.reason}) in {v.seconds:.2f} s"
        if v.status == "safe":  # (rclpy forbids one call site with two severities)
            self.get_logger().info(text)
        elif v.status == "unsafe":
            self.get_logger().warning(text)
        else:                   # queue full, evaluation failed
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
