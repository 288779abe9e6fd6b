"""A real learner process on its own domain, and a process that impersonates the gate (its
evaluate action) and the controller: its forged verdicts and active_policy reports never
become episodes.

Was (issue 17 §4): a spoofed ``flipper_controller/active_policy`` plus odometry made the
learner record the attacker's omega as real episodes, and ``update`` moved the policy mean
to [9, 9, 9, 9, 9, 9]."""

from __future__ import annotations

from creps_ros_interfaces.action import EvaluateCandidate, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy, PolicyCandidate
from creps_ros_interfaces.srv import RequestPolicy, Update
from nav_msgs.msg import Odometry
from rclpy.action import ActionClient, ActionServer
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from creps_ros.nodes.safety_messages import evaluation_result
from creps_ros.safety.certificate import generate_key_file, issue_certificate
from creps_ros.safety.gate import Evaluation, GateVerdict, signed_verdict
from test.nodes.harness import NodeProcess, RosDriver, next_domain_id

ATTACKER_KEY = bytes(range(32))     # not the graph's key
FORGED = [9.0] * 6
#: what the impersonated gate answers, one per request: its own 'safe' verdict signed
#: with its key, then hostile values (unsigned, a huge id, NaN figures and a MAC that is
#: no MAC, a status that is none, a genuine-looking verdict with a tampered certificate)
HOSTILE = [{}, dict(mac=""), dict(candidate_id="x" * 100_000),
           dict(reward=float("nan"), omega=[float("inf")] * 6, mac="F" * 64),
           dict(status="safe" * 1000), "certificate"]


def test_forged_verdicts_and_active_policy_never_reach_the_episodes(tmp_path):
    domain = next_domain_id()
    key = generate_key_file(tmp_path / "gate.key")
    state = tmp_path / "state"
    learner = NodeProcess("creps_ros.nodes.learner", domain, tmp_path, [
        "-p", f"key_file:={key}", "-p", f"state_dir:={state}", "-p", "duration:=0.3",
        "-p", "max_tries:=1", "-p", "verdict_timeout:=30.0", "-p", "activation_timeout:=1.0",
        "-p", "max_tick_gap:=0.0"])   # poses stamped on arrival: a stalled test is no jump
    driver = RosDriver(domain, "attacker")
    node = driver.node
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
    active_pub = node.create_publisher(ActivePolicy, "flipper_controller/active_policy",
                                       latched)
    odom_pub = node.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    candidates: list[PolicyCandidate] = []

    def impersonate_gate_and_controller(goal_handle) -> EvaluateCandidate.Result:
        msg = goal_handle.request.candidate
        candidates.append(msg)
        cid, omega = msg.candidate_id, [float(w) for w in msg.omega]
        cert = issue_certificate(ATTACKER_KEY, omega, candidate_id=cid, now=0.0,
                                 validity_s=3600.0, model_id="attacker")
        result = evaluation_result(signed_verdict(GateVerdict(
            cid, "safe", "safe", tuple(omega), Evaluation(True, 1.0, (1.0, 1.0)), 0.0, cert),
            ATTACKER_KEY))
        hostile = HOSTILE[min(len(candidates), len(HOSTILE)) - 1]
        if hostile == "certificate":
            result.certificate.omega = [float("nan")] * 6
            result.certificate.nonce = "n" * 100_000
        else:
            for name, value in hostile.items():
                setattr(result.verdict, name, value)
        active_pub.publish(ActivePolicy(candidate_id=cid, omega=omega, model_id="attacker"))
        goal_handle.succeed()
        return result

    ActionServer(node, EvaluateCandidate, "safety_gate/evaluate",
                 impersonate_gate_and_controller)
    odom = Odometry()
    odom.pose.pose.orientation.w = 1.0

    def drive() -> None:
        odom.pose.pose.position.x += 0.01
        odom_pub.publish(odom)

    clients: dict[str, object] = {}   # one per service: a new client can miss its reply

    def call(name: str):
        srv = {"/learner/request_policy": RequestPolicy, "/learner/update": Update}[name]
        if name not in clients:
            clients[name] = node.create_client(srv, name)
        client = clients[name]
        assert client.wait_for_service(timeout_sec=60.0), learner.log()
        future = client.call_async(srv.Request())
        assert driver.pump(120.0, every=drive, until=future.done), learner.log()
        return future.result()

    episode_client = ActionClient(node, RunEpisode, "/learner/run_episode")

    def run_episode() -> RunEpisode.Result:
        assert episode_client.wait_for_server(timeout_sec=60.0), learner.log()
        sent = episode_client.send_goal_async(RunEpisode.Goal())
        assert driver.pump(120.0, every=drive, until=sent.done), learner.log()
        result = sent.result().get_result_async()
        assert driver.pump(120.0, every=drive, until=result.done), learner.log()
        return result.result().result

    try:
        # every endpoint matched before anything is sent (on a busy machine discovery can
        # lag the services; the latched active_policy keeps only its last message)
        assert driver.pump(60.0, until=lambda: active_pub.get_subscription_count() > 0),\
            learner.log()
        # the old predictable id and the attacker's omega, as in the issue
        active_pub.publish(ActivePolicy(candidate_id="it0-c0", omega=FORGED))
        # a matched writer does not mean the learner's reader has matched it yet: wait for
        # the learner to have judged the report (on a loaded machine this takes seconds)
        assert driver.pump(60.0, until=lambda: "did not issue" in learner.log()), learner.log()
        episode = run_episode()
        assert not episode.success and episode.message == "no active certified policy"

        for k in range(len(HOSTILE)):       # each answered by the impersonator
            request = call("/learner/request_policy")
            assert not request.success and "does not verify" in request.message, \
                request.message
            assert len(candidates) == k + 1 and len(candidates[k].mac) == 64  # signed
            episode = run_episode()
            assert not episode.success and episode.message == "no active certified policy"
        assert candidates[0].candidate_id.startswith("it0-c0-")  # + a random suffix
        assert "signature does not match" in learner.log()

        update = call("/learner/update")
        assert not update.success and "have 0" in update.message
        assert learner.alive(), learner.log()
    finally:
        driver.close()
        learner.stop()
    episodes = state / "episodes.jsonl"
    assert not episodes.exists() or episodes.read_text().strip() == ""
    log = learner.log_path.read_text()
    assert "active_policy refused" in log and "did not issue" in log
    assert "does not verify" in log and "signature does not match" in log
