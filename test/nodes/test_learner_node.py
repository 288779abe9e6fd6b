"""The learner node's subscriptions survive any message and its services and actions still
answer; episodes are recorded only for the candidates it issued and the gate certified
(in-process node; its callbacks are called directly, as its executor would, an action's
with a :class:`GoalHandle` in place of rclpy's server goal handle)."""

from __future__ import annotations

import math
import threading
import time

import pytest
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from creps_ros_interfaces.action import LearnInSim, RunEpisode
from creps_ros_interfaces.msg import ActivePolicy as ActivePolicyMsg
from creps_ros_interfaces.msg import ControllerState, UnsafeEvent
from creps_ros_interfaces.msg import GateVerdict as VerdictMsg
from creps_ros_interfaces.srv import RequestPolicy, Update
from nav_msgs.msg import Odometry
from rclpy.context import Context
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from creps_ros.common.stamps import seconds_of
from creps_ros.learning.candidate import Candidate
from creps_ros.nodes.fields import constraint_vector
from creps_ros.nodes.safety_messages import candidate_from_msg
from creps_ros.safety.certificate import generate_key_file, issue_certificate, load_key
from test.nodes.harness import next_domain_id

OMEGA = [0.5, 2.0, 0.3, 0.0, 0.0, -0.2]
#: the candidate id the tests bind (set by the fixture: ids carry a random suffix)
ACTIVE: dict = {}


@pytest.fixture
def learner(tmp_path):
    from creps_ros.nodes.learner import LearnerNode

    key_path = generate_key_file(tmp_path / "gate.key")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=[
        "--ros-args", "-p", f"state_dir:={tmp_path / 'state'}", "-p", "duration:=0.1",
        "-p", f"key_file:={key_path}",
        # Episode.finish ends an episode by moving the clock on to 1e6 s: the clock-jump
        # check is off here, and on in its own test below
        "-p", "max_tick_gap:=0.0"])
    node = LearnerNode(context=ctx)
    node.test_key = load_key(key_path)
    cand = node.desk.binding.issue(Candidate(0, 0, tuple(OMEGA)))   # as a request would, certified
    assert node.desk.binding.on_certified(cand.id, cand.omega) is None
    ACTIVE.clear()
    ACTIVE.update(candidate_id=cand.id, omega=OMEGA)
    yield node
    node.destroy_node()
    if ctx.ok():  # a test may have shut it down
        rclpy.shutdown(context=ctx)


def odometry(x: float, qw: float = 1.0, qx: float = 0.0) -> Odometry:
    msg = Odometry()
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = qw
    msg.pose.pose.orientation.x = qx
    return msg


class GoalHandle:
    """What an action's execute callback uses of rclpy's ServerGoalHandle: the goal, the
    feedback it publishes, a cancel request and the final state it sets."""

    def __init__(self, request) -> None:
        self.request, self.feedback, self.state = request, [], None
        self.is_cancel_requested = False

    def publish_feedback(self, feedback) -> None:
        self.feedback.append(feedback)

    def succeed(self) -> None:
        self.state = "succeeded"

    def abort(self) -> None:
        self.state = "aborted"

    def canceled(self) -> None:
        self.state = "canceled"


def run_episode(node, goal: RunEpisode.Goal | None = None,
                handle: GoalHandle | None = None) -> RunEpisode.Result:
    handle = handle or GoalHandle(goal or RunEpisode.Goal())
    out: dict = {}
    thread = threading.Thread(target=lambda: out.update(result=node.execute_episode(handle)))
    thread.start()
    while thread.is_alive():   # the robot: a tick (pose and controller state) every 5 ms
        if node.session.drive is not None and node.session.pose is not None:
            node.session.ticks([(round(node._now() * 1e9), node.session.pose)])
        thread.join(0.005)
    result = out["result"]
    # a goal ends succeeded exactly when the result says so (cancelled: see the tests)
    assert handle.state == ("succeeded" if result.success else
                            "canceled" if handle.is_cancel_requested else "aborted")
    return result


def learn_in_sim(node, goal: LearnInSim.Goal | None = None,
                 handle: GoalHandle | None = None) -> LearnInSim.Result:
    return node.execute_sim(handle or GoalHandle(goal or LearnInSim.Goal()))


class Episode:
    """run_episode on a thread with the node's clock stopped: the episode records until
    :meth:`finish` moves the clock past its end (no timing in the test)."""

    def __init__(self, node, goal: RunEpisode.Goal | None = None) -> None:
        self.node, self.t, self.result = node, 0.0, {}
        self.handle = GoalHandle(goal or RunEpisode.Goal())
        node._now = lambda: self.t
        self.thread = threading.Thread(target=lambda: self.result.update(
            resp=run_episode(node, handle=self.handle)))
        self.thread.start()
        # the drive starts at the first tick (odometry and a controller state) once the
        # episode waits for it; the first feedback follows (``session.recording`` is set just
        # before, and a test acting in between would race the episode's start)
        while node.session.drive is None and self.thread.is_alive():
            self.thread.join(0.001)
        if self.thread.is_alive():
            self.tick()
        while not self.handle.feedback and self.thread.is_alive():
            self.thread.join(0.001)
        assert node.session.recording and self.handle.feedback

    def tick(self) -> None:
        """A tick now: the latest pose with a controller state of this time."""
        self.node.session.ticks([(round(self.t * 1e9), self.node.session.pose)])

    def finish(self) -> RunEpisode.Result:
        self.t = 1e6
        if self.thread.is_alive() and self.node.session.drive is not None:
            self.tick()
        return self.join()

    def join(self) -> RunEpisode.Result:
        self.thread.join(timeout=60.0)
        assert not self.thread.is_alive(), "run_episode did not return"
        return self.result["resp"]


def active_msg(doc: dict, **fields) -> ActivePolicyMsg:
    """The controller's ActivePolicy report of ``doc`` (candidate_id, omega)."""
    return ActivePolicyMsg(candidate_id=doc["candidate_id"], omega=list(doc["omega"]),
                           model_id="m", activated_at=1.0, **fields)


@pytest.mark.parametrize("bad", [
    {"candidate_id": "x" * 100_000}, {"omega": [math.nan] * 6},
    {"omega": [0.5, math.inf, 0.3, 0.0, 0.0, -0.2]}, {"omega": [-1e308 * 10] + [0.0] * 5},
])
def test_an_unexpected_active_policy_is_ignored_and_the_services_answer(learner, bad):
    """Was: the message was stored as it came and run_episode raised on it (TypeError,
    KeyError, ValueError): the node exited and the service call was never answered."""
    text = active_msg(dict({"candidate_id": "x", "omega": OMEGA}, **bad))
    learner._on_active(text)                               # never raises
    learner._on_odom(odometry(0.0))
    resp = run_episode(learner)
    assert not resp.success and resp.message == "no active certified policy"
    learner._on_active(active_msg(ACTIVE))
    learner._on_active(text)                               # the previous one stays
    resp = run_episode(learner)
    assert resp.success, resp.message
    assert learner.learner.episodes[-1].candidate_id == ACTIVE["candidate_id"]


def test_non_finite_odometry_during_an_episode_is_dropped(learner):
    """Was: a NaN pose became the episode's end point, record_episode raised ValueError and
    the node exited. Now every bad sample is dropped and the last good pose counts."""
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_odom(odometry(0.06))
    for msg in [odometry(math.nan), odometry(math.inf), odometry(0.1, qw=1e200),
                odometry(0.1, qw=0.0), odometry(0.1, qx=math.nan)]:
        learner._on_odom(msg)
    resp = episode.finish()
    assert resp.success, resp.message
    ep = learner.learner.episodes[-1]
    assert ep.extra["distance"] == pytest.approx(0.06)
    assert math.isfinite(ep.reward) and ep.constraints == [1.0, 1.0]


def test_unreadable_unsafe_events_and_states_never_stop_an_episode(learner):
    """Was: json.loads raised ValueError on a 5000-digit integer inside the subscription
    callback and the node exited. An unreadable event still counts as unsafe; a state of
    an unknown mode is dropped, a non-finite pitch not kept."""
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_event(UnsafeEvent(header=Header(stamp=TimeMsg(sec=1)), cause="tip_over",
                                  value=math.inf))
    for k in range(20):
        learner._on_event(UnsafeEvent(value=math.nan, cause="x" * 100_000 if k % 2 else ""))
    learner._on_state(ControllerState(mode=7, saturated=True))
    learner._on_state(ControllerState(mode=255, pitch=math.nan))
    learner._on_state(controller_state(policy_ran=True, saturated=True, pitch=math.nan))
    learner._on_state(controller_state(policy_ran=True, saturated=True))
    resp = episode.finish()
    assert resp.success, resp.message
    ep = learner.learner.episodes[-1]
    assert ep.constraints == [0.0, 0.0]            # unsafe; saturated in the two good states
    assert ep.extra["n_events"] == 21 and len(ep.extra["events"]) == 10
    assert {e["cause"] for e in ep.extra["events"]} == {"unreadable"}


def test_long_services_run_one_at_a_time(learner):
    from creps_ros.learning.learner_service import BUSY

    learner._active = None
    with learner.service.lock:  # as if another long service were running
        for service, srv in ((learner.request_policy, RequestPolicy),
                             (learner.update, Update)):
            resp = service(srv.Request(), srv.Response())
            assert not resp.success and resp.message == BUSY
        for execute, action in ((run_episode, RunEpisode), (learn_in_sim, LearnInSim)):
            handle = GoalHandle(action.Goal())
            result = execute(learner, handle=handle)
            assert not result.success and result.message == BUSY
            assert handle.state == "aborted" and handle.feedback == []
    # free again: each service answers for itself (here: nothing to run on)
    assert run_episode(learner).message == "no active certified policy"
    assert not learner.service.lock.locked()


# ----------------------------------------------------------------------------- binding


class FakeGate:
    """Stands in for the gate's action (the learner's ``gate``): each candidate the
    learner sends is checked with the key, judged, and answered at once with the
    EvaluateCandidate result the gate would send, read back through the learner's own
    verification (:func:`~creps_ros.nodes.gate_client.verify_result`); then the
    controller reports a certified one active."""

    def __init__(self, node, safe=lambda omega: True, activate=True, answer=None) -> None:
        self.node, self.safe, self.activate, self.sent = node, safe, activate, []
        self.answer = answer or self.verdict

    def verdict(self, cid, omega):
        from creps_ros.safety.gate import Evaluation, GateVerdict

        if self.safe(omega):
            cert = issue_certificate(self.node.test_key, omega, candidate_id=cid,
                                     now=self.node._now(), validity_s=60.0, model_id="m")
            return GateVerdict(cid, "safe", "safe", tuple(omega),
                               Evaluation(True, 1.0, (1.0, 1.0)), 0.1, cert)
        return GateVerdict(cid, "unsafe", "unsafe: tip_over", tuple(omega),
                           Evaluation(False, 0.0, (0.0, 1.0), "v1", "tip_over"), 0.1)

    def judge(self, candidate, timeout):
        from creps_ros.nodes.gate_client import verify_result
        from creps_ros.nodes.safety_messages import candidate_to_msg, evaluation_result
        from creps_ros.safety.certificate import CertificateVerifier
        from creps_ros.safety.gate import parse_candidate, signed_verdict
        from creps_ros.safety.signing import sign_candidate

        key = self.node.test_key
        msg = candidate_to_msg(sign_candidate(key, candidate.id, candidate.omega,
                                              iteration=candidate.iteration))
        cid, omega = parse_candidate(candidate_from_msg(msg), key)   # or raises
        assert msg.iteration == self.node.learner.iteration
        self.sent.append((cid, omega.tolist()))
        v = signed_verdict(self.answer(cid, omega), key)
        verdict = verify_result(key, CertificateVerifier(key), self.node._now(), candidate,
                                evaluation_result(v))
        if v.status == "safe" and self.activate:
            threading.Timer(0.02, self.node._on_active, (active_msg(
                {"candidate_id": cid, "omega": omega.tolist()}),)).start()
        return verdict


def request_policy(node) -> RequestPolicy.Response:
    return node.request_policy(RequestPolicy.Request(), RequestPolicy.Response())


def test_a_certified_activated_candidate_is_recorded_with_its_exact_omega(learner):
    gate = learner.gate = FakeGate(learner, safe=lambda omega: len(gate.sent) > 1)
    resp = request_policy(learner)
    assert resp.success, resp.message
    (unsafe_id, _), (cid, omega) = gate.sent           # one unsafe, resampled, one safe
    assert cid in resp.message and cid.startswith("it0-c")
    # the typed answer: the candidate it activated and the gate's verdict on it
    assert resp.candidate_id == cid and list(resp.omega) == omega and resp.attempts == 2
    v = resp.verdict
    assert v.candidate_id == cid and v.status == VerdictMsg.STATUS_SAFE and v.safe
    assert list(v.omega) == omega and v.reward == 1.0
    assert constraint_vector(v.constraints) == [1.0, 1.0]
    assert v.seconds == 0.1 and len(v.mac) == 64
    assert unsafe_id != cid and len(cid.rsplit("-", 1)[1]) == 16      # random suffix
    learner._on_odom(odometry(0.0))
    assert run_episode(learner).success
    ep = learner.learner.episodes[-1]
    assert ep.candidate_id == cid and ep.omega == omega


def test_one_episode_per_candidate_and_none_after_an_update(learner):
    gate = learner.gate = FakeGate(learner, safe=lambda omega: True)
    assert request_policy(learner).success
    learner._on_odom(odometry(0.0))
    assert run_episode(learner).success
    again = run_episode(learner)
    assert not again.success and "already has an episode" in again.message
    assert request_policy(learner).success
    assert run_episode(learner).success
    assert len(learner.learner.pending_real_episodes()) == 2
    assert [e.candidate_id for e in learner.learner.episodes] == [c for c, _ in gate.sent]
    up = learner.update(Update.Request(), Update.Response())
    assert up.success, up.message
    assert up.n_episodes == 2 and up.iteration == learner.learner.iteration
    assert len(up.expected_constraints) == 2 and math.isfinite(up.expected_reward)
    assert up.kl >= 0.0 and up.policy_kl >= 0.0 and up.status
    assert list(up.new_mean) == pytest.approx(learner.learner.policy.mean())
    # the candidate still active was drawn from the policy before the update
    stale = run_episode(learner)
    assert not stale.success and "not drawn from the current policy" in stale.message
    assert len(learner.learner.episodes) == 2


def test_a_forged_active_policy_never_reaches_the_dataset(learner):
    """Was: {"candidate_id": "it0-c0", "omega": [9]*6} on active_policy became episodes."""
    learner._on_odom(odometry(0.0))
    for forged in ({"candidate_id": "it0-c0", "omega": [9.0] * 6},           # never issued
                   {"candidate_id": ACTIVE["candidate_id"], "omega": [9.0] * 6}):  # its id
        learner._on_active(active_msg(forged))
        resp = run_episode(learner)
        assert not resp.success and resp.message == "no active certified policy"
    assert learner.learner.episodes == []
    learner._on_active(active_msg(ACTIVE))   # the genuine report binds again
    assert run_episode(learner).success
    assert [e.omega for e in learner.learner.episodes] == [OMEGA]


def test_a_safe_verdict_counts_only_with_a_genuine_certificate_for_its_candidate():
    """A process that answers as the gate: a result signed with another key, a safe
    verdict whose certificate is forged, for another candidate, tampered (NaN, another
    omega, a long id, a bad MAC) or missing, and a genuine answer about another
    candidate are refused with the reason; the genuine one verifies."""
    import dataclasses

    from creps_ros.nodes.gate_client import verify_result
    from creps_ros.nodes.safety_messages import evaluation_result
    from creps_ros.safety.certificate import CertificateVerifier
    from creps_ros.safety.gate import Evaluation, GateVerdict, signed_verdict

    key, other = bytes(range(1, 33)), bytes(range(32))
    cand = Candidate(0, 1, tuple(OMEGA)).issued("0123456789abcdef")
    cid, now = cand.id, 100.0

    def cert(k=key, c=cid, omega=OMEGA):
        return issue_certificate(k, omega, candidate_id=c, now=now, validity_s=60.0,
                                 model_id="m")

    def result(certificate, k=key, c=cid):
        return evaluation_result(signed_verdict(GateVerdict(
            c, "safe", "safe", tuple(OMEGA), Evaluation(True, 1.0, (1.0, 1.0)), 0.1,
            certificate), k))

    def verify(res):
        return verify_result(key, CertificateVerifier(key), now, cand, res)

    genuine = cert()
    hostile = [result(genuine, k=other), result(cert(k=other)),
               result(cert(c="it0-c9-0123456789abcdef")),
               result(dataclasses.replace(genuine, omega=(*OMEGA[:5], float("nan")))),
               result(dataclasses.replace(genuine, omega=(9.0,) * 6)),
               result(dataclasses.replace(genuine, candidate_id=cid + "x" * 200)),
               result(dataclasses.replace(genuine, mac="0" * 64)), result(None),
               result(cert(c="it0-c2-0123456789abcdef"), c="it0-c2-0123456789abcdef")]
    for forged in hostile:
        answer = verify(forged)
        assert isinstance(answer, str) and cid in answer, answer
    verdict = verify(result(genuine))
    assert verdict.checked.status == "safe" and verdict.checked.certificate.omega == cand.omega


def test_a_forged_safe_verdict_certifies_nothing(learner):
    """The learner's request with a gate whose answers do not verify: it ends with the
    reason, and nothing is bound."""
    from creps_ros.safety.gate import Evaluation, GateVerdict

    other = bytes(range(32))

    def forged(cid, omega):
        cert = issue_certificate(other, omega, candidate_id=cid, now=learner._now(),
                                 validity_s=60.0, model_id="m")
        return GateVerdict(cid, "safe", "safe", tuple(omega),
                           Evaluation(True, 1.0, (1.0, 1.0)), 0.1, cert)

    learner.gate = FakeGate(learner, answer=forged)
    resp = request_policy(learner)
    assert not resp.success and "does not verify" in resp.message
    learner._on_odom(odometry(0.0))
    assert run_episode(learner).message == "no active certified policy"


def test_without_a_gate_no_candidate_is_sent_into_the_void(learner):
    from rclpy.parameter import Parameter

    learner.set_parameters([Parameter("verdict_timeout", value=1.0)])
    t0 = time.monotonic()
    resp = request_policy(learner)
    assert not resp.success and resp.attempts == 1
    assert resp.message == "no safety gate serves safety_gate/evaluate (waited 1 s)"
    assert time.monotonic() - t0 >= 1.0


def test_a_rejected_verdict_ends_the_request_instead_of_resampling(learner):
    from creps_ros.safety.gate import GateVerdict

    gate = learner.gate = FakeGate(learner, answer=lambda cid, omega: GateVerdict(
        cid, "rejected", "queue full", None, None, 0.0))
    resp = request_policy(learner)
    assert not resp.success and "rejected" in resp.message and "queue full" in resp.message
    assert len(gate.sent) == 1
    assert resp.candidate_id == "" and resp.attempts == 1
    assert resp.verdict.status == VerdictMsg.STATUS_REJECTED and not resp.verdict.safe
    assert math.isnan(resp.verdict.reward) and resp.verdict.reason == "queue full"


def test_an_episode_during_which_the_active_policy_changed_is_recorded_as_aborted(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_active(active_msg(ACTIVE))     # reported again: no change
    assert episode.finish().success
    for k, changed in enumerate(([], [True]), start=1):  # changed; changed and back
        cand = learner.desk.binding.issue(Candidate(0, k, tuple(OMEGA)))  # one episode each
        assert learner.desk.binding.on_certified(cand.id, cand.omega) is None
        active = {"candidate_id": cand.id, "omega": OMEGA}
        learner._on_active(active_msg(active))
        learner._on_odom(odometry(0.0))
        episode = Episode(learner)
        learner._on_active(active_msg({"candidate_id": "x", "omega": [9.0] * 6}))
        if changed:
            learner._on_active(active_msg(active))
        resp = episode.finish()
        assert not resp.success and "aborted" in resp.message, resp.message
        assert "not the active one throughout" in resp.message
    episodes = learner.learner.episodes
    assert [e.aborted is None for e in episodes] == [True, False, False]
    assert [e.episode_id for e in learner.learner.pending_real_episodes()] == \
        [episodes[0].episode_id]


def controller_state(policy_ran: bool, saturated: bool = False,
                     pitch: float = 0.0) -> ControllerState:
    """The flipper controller's state of one command."""
    return ControllerState(pitch=pitch, mode=ControllerState.MODE_POLICY if policy_ran
                           else ControllerState.MODE_SAFE, saturated=saturated)


def test_an_operator_abort_ends_the_episode_and_keeps_it_out_of_updates(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    idle = learner.abort_episode(Trigger.Request(), Trigger.Response())
    assert not idle.success and "no episode" in idle.message
    episode = Episode(learner)
    learner._on_odom(odometry(0.05))
    assert learner.abort_episode(Trigger.Request(), Trigger.Response()).success
    resp = episode.join()                     # ends without the clock moving: aborted
    assert not resp.success and "operator" in resp.message
    (rec,) = learner.learner.episodes
    assert rec.aborted.startswith("operator") and rec.candidate_id == ACTIVE["candidate_id"]
    assert learner.learner.pending_real_episodes() == []
    again = run_episode(learner)              # the aborted episode used up its candidate
    assert not again.success and "already has an episode" in again.message


@pytest.mark.parametrize("safe_states, aborted", [(0, False), (2, False), (6, True)])
def test_an_episode_held_in_the_safe_pose_is_aborted(learner, safe_states, aborted):
    """duration 0.1 s, a state every 0.01 s: the safe pose for 0.06 s exceeds a 0.05 s
    allowance."""
    learner.p["max_safe_pose_time"] = 0.05
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    for k in range(10):
        episode.t = 0.01 * k
        learner._on_state(controller_state(policy_ran=k >= safe_states))
    resp = episode.finish()
    (rec,) = learner.learner.episodes
    assert resp.success is not aborted, resp.message
    assert (rec.aborted is not None) is aborted
    if aborted:
        assert "safe pose for 0.06 s" in rec.aborted and "6 of 10 states" in rec.aborted
    assert rec.extra["safe_pose_fraction"] == pytest.approx(safe_states / 10)


def test_the_safe_pose_is_measured_in_time_not_in_states(learner):
    """The controller publishes one state per command: fast while the policy runs (IMU
    rate), slow in the safe pose (watchdog rate). 2 safe states of 42 span 0.08 s."""
    learner.p["max_safe_pose_time"] = 0.05
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    for k in range(20):                         # policy at 1 kHz
        episode.t = 0.001 * k
        learner._on_state(controller_state(policy_ran=True))
    for t in (0.02, 0.06):                      # safe pose at 25 Hz for 0.08 s
        episode.t = t
        learner._on_state(controller_state(policy_ran=False))
    for k in range(20):
        episode.t = 0.1 + 0.0001 * k            # the policy again, until the end
        learner._on_state(controller_state(policy_ran=True))
    resp = episode.finish()
    assert not resp.success and "safe pose for 0.08 s" in resp.message, resp.message


def test_a_shield_state_stops_the_episode_as_shielded(learner):
    """A MODE_SHIELD state (the controller's tilt shield latched) stops the episode as an
    abort does: recorded as aborted, outcome shielded, never pending for an update; later
    shield states of the same episode change nothing."""
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    learner._on_state(controller_state(policy_ran=True))
    learner._on_odom(odometry(0.05))
    for _ in range(3):
        learner._on_state(ControllerState(pitch=-0.6, mode=ControllerState.MODE_SHIELD))
    resp = episode.join()                     # ends without the clock moving: stopped
    assert not resp.success and "shielded: the controller's tilt shield" in resp.message
    (rec,) = learner.learner.episodes
    assert rec.aborted.startswith("shielded: ") and "pitch -34.4 deg" in rec.aborted
    assert rec.extra["outcome"] == "shielded"
    assert learner.learner.pending_real_episodes() == []


def test_an_abort_before_the_rover_moves_records_nothing(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    learner.session._in_episode = True                  # as run_episode sets it on entry
    assert learner.abort_episode(Trigger.Request(), Trigger.Response()).success
    learner.session._in_episode = False
    real_clear = learner.session.abort.clear
    learner.session.abort.clear = lambda: None         # the abort lands during the setup
    try:
        resp = run_episode(learner)
    finally:
        learner.session.abort.clear = real_clear
    assert not resp.success and "before the rover moved" in resp.message
    assert learner.learner.episodes == []
    assert run_episode(learner).success         # the candidate was not used up


def test_an_episode_waits_for_its_first_odometry(learner):
    """Was: an episode that found no odometry once its reset had settled was refused ("no
    odometry"). On a busy machine the demo's first episode was refused so, then driven after
    a second reset with a map of more scans, and its reward differed from an idle run's."""
    learner._on_active(active_msg(ACTIVE))
    handle = GoalHandle(RunEpisode.Goal())
    out: dict = {}
    thread = threading.Thread(target=lambda: out.update(r=learner.execute_episode(handle)))
    thread.start()
    while learner.session.drive is None and thread.is_alive():
        thread.join(0.001)
    assert thread.is_alive(), out["r"].message      # waiting for a tick, not refused
    learner._on_odom(odometry(0.0))
    while thread.is_alive():                        # then a tick every 5 ms
        learner.session.ticks([(round(learner._now() * 1e9), learner.session.pose)])
        thread.join(0.005)
    assert out["r"].success, out["r"].message
    (rec,) = learner.learner.episodes
    assert rec.aborted is None


class ResetService:
    """sim_rover's ~/reset as the learner's client sees it: answers that it placed the robot
    at ``placed`` [s] and moves the node's clock on to ``clock_after`` [s] (lock-step's
    settle time ran on while the answer travelled)."""

    def __init__(self, episode_clock: dict, placed: float, clock_after: float) -> None:
        self.clock, self.placed, self.clock_after = episode_clock, placed, clock_after
        self.called = threading.Event()

    def wait_for_service(self, timeout_sec: float) -> bool:
        return True

    def call(self, request):
        from creps_ros_interfaces.srv import ResetRobot

        self.clock["t"] = self.clock_after
        self.called.set()
        sec = int(self.placed)
        return ResetRobot.Response(success=True, message="placed", stamp=TimeMsg(
            sec=sec, nanosec=round((self.placed - sec) * 1e9)))


def test_an_episode_starts_its_settle_time_after_the_reset_not_after_the_answer(learner):
    """The robot was placed at 1.0 s and the answer came at 1.3 s (the settle time runs in
    lock-step at once): with reset_settle_time 0.5 the drive starts at the tick of 1.5 s
    (was: 1.8 s, the clock as the answer came; in lock-step time holds at 1.5 s, and the
    episode waited for a tick that never came)."""
    clock = {"t": 1.0}
    learner._now = lambda: clock["t"]
    learner.p["reset_settle_time"] = 0.5
    learner.reset_client = reset = ResetService(clock, placed=1.0, clock_after=1.3)
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    handle = GoalHandle(RunEpisode.Goal())
    out: dict = {}
    thread = threading.Thread(target=lambda: out.update(r=learner.execute_episode(handle)))
    thread.start()
    assert reset.called.wait(60)
    clock["t"] = 1.5                                # the clock the settle time ends at
    deadline = time.monotonic() + 30
    while learner.session.drive is None and thread.is_alive():
        assert time.monotonic() < deadline, "still waiting for a start after 1.5 s"
        thread.join(0.001)
    learner.session.ticks([(1_450_000_000, learner.session.pose)])
    assert learner.session.drive.start is None             # 1.45 s: still settling
    learner.session.ticks([(1_500_000_000, learner.session.pose)])
    drive = learner.session.drive
    assert drive.start is not None and drive.start[0] == 1_500_000_000
    clock["t"] = 1e6
    learner.session.ticks([(10**15, learner.session.pose)])
    thread.join(60)
    assert out["r"].success, out["r"].message


@pytest.mark.parametrize("odom", [False, True])
def test_an_episode_without_ticks_ends_aborted_after_tick_timeout(learner, odom):
    """No tick (odometry paired with a controller state) for tick_timeout of wall time: the
    rover is told to stop and the episode ends aborted, its candidate used up (was: it
    waited for ever, and a goal on a robot whose odometry died never answered)."""
    learner.p["tick_timeout"] = 0.2
    learner._on_active(active_msg(ACTIVE))
    if odom:
        learner._on_odom(odometry(0.0))
    resp = learner.execute_episode(GoalHandle(RunEpisode.Goal()))
    assert not resp.success and resp.aborted, resp.message
    assert "no tick" in resp.message and "tick_timeout 0.2 s" in resp.message
    assert "the drive did not start" in resp.message
    (rec,) = learner.learner.episodes
    assert rec.aborted.startswith("no tick")
    assert learner.learner.pending_real_episodes() == []


def test_a_clock_jump_during_an_episode_records_it_as_aborted(learner):
    """Was: a /clock jump of +1000 s two seconds into an episode ended it at once and
    recorded it as valid (reward 0.198 for 0.6 m), and it entered the next update."""
    learner.p["max_tick_gap"] = 1.0
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    episode.t = 0.05
    episode.tick()
    resp = episode.finish()                   # the clock on to 1e6 s: a jump
    assert not resp.success and resp.aborted, resp.message
    assert "the robot's clock jumped forward" in resp.message
    (rec,) = learner.learner.episodes
    assert rec.aborted.startswith("the robot's clock jumped forward")
    assert learner.learner.pending_real_episodes() == []


def test_a_shutdown_during_an_episode_records_it_as_aborted(learner):
    """Was: the zero-velocity command after the loop raised on the dead context, so the
    episode was neither recorded nor answered."""
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    episode = Episode(learner)
    rclpy.shutdown(context=learner.context)
    resp = episode.join()
    assert not resp.success and "interrupted" in resp.message, resp.message
    (rec,) = learner.learner.episodes
    assert rec.aborted.startswith("interrupted")


def test_the_learner_needs_the_key(tmp_path):
    from creps_ros.nodes.learner import LearnerNode

    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain_id(), args=[
        "--ros-args", "-p", f"state_dir:={tmp_path / 'state'}"])
    try:
        with pytest.raises(ValueError, match="key_file"):
            LearnerNode(context=ctx)
    finally:
        rclpy.shutdown(context=ctx)


def test_a_simulation_phase_never_drops_pending_real_episodes(learner):
    import numpy as np

    learner.learner.record_episode("it0-c0-x", np.zeros(6), 0.5, [1.0, 1.0], source="real")
    handle = GoalHandle(LearnInSim.Goal())
    resp = learn_in_sim(learner, handle=handle)
    assert not resp.success and "wait for an update" in resp.message
    assert handle.state == "aborted" and resp.iterations_done == 0
    assert not learner.service.lock.locked() and learner.learner.iteration == 0
    assert len(learner.learner.pending_real_episodes()) == 1


def test_a_verdict_whose_figures_do_not_read_keeps_their_defaults():
    from creps_ros_interfaces.msg import ConstraintValue, Margin

    from creps_ros.nodes.safety_messages import reported_verdict

    received = VerdictMsg(candidate_id="c1", status="safe", safe=True, reason="r" * 10_000,
                          omega=[1.0, 2.0], reward=float("inf"),
                          constraints=[ConstraintValue(name="safety", value=float("nan")),
                                       ConstraintValue(name="within_limits", value=1.0)],
                          margins=[Margin(name="tilt", value=0.5),
                                   Margin(name="hit", value=float("nan"))],
                          seconds=float("nan"), failing_variant="v" * 1000,
                          event="tip_over", mac="m" * 10_000)
    msg = reported_verdict(received, "c1", "unsafe")
    assert (msg.candidate_id, msg.status, msg.safe) == ("c1", VerdictMsg.STATUS_UNSAFE,
                                                        False)   # as the MAC covers them
    assert msg.reason == "r" * 200
    assert list(msg.constraints) == [] and math.isnan(msg.reward)
    assert msg.margins == [] and msg.seconds == 0.0 and msg.failing_variant == ""
    assert msg.event == "tip_over" and list(msg.omega) == [1.0, 2.0] and msg.mac == ""
    many = VerdictMsg(omega=[0.0] * 10_000, margins=[Margin(name="m", value=0.0)] * 1000)
    short = reported_verdict(many, "c1", "unsafe")
    assert list(short.omega) == [] and short.margins == []


# ----------------------------------------------------------------------------- actions


class Twists:
    """Stands in for the cmd_vel publisher: keeps what the learner sends."""

    def __init__(self) -> None:
        self.sent: list[float] = []

    def publish(self, msg) -> None:
        self.sent.append(msg.linear.x)


def test_an_episode_goal_gives_feedback_and_a_result(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    twists = learner.cmd_pub = Twists()
    episode = Episode(learner, RunEpisode.Goal(duration=1.0))
    fb = episode.handle.feedback
    for k in range(1, 4):
        learner._on_odom(odometry(0.01 * k))
        learner._on_state(controller_state(policy_ran=True, pitch=0.1 * k))
        n = len(fb)
        episode.t = 0.1 * k + 0.001             # one feedback per 0.1 s of the node clock
        for _ in range(1000):
            if len(fb) > n:
                break
            episode.thread.join(0.005)
        assert len(fb) == n + 1
    result = episode.finish()
    assert result.success and episode.handle.state == "succeeded", result.message
    rec = learner.learner.episodes[-1]
    assert (result.episode_id, result.reward) == (rec.episode_id, rec.reward)
    assert result.safe and result.within_limits == 1.0 and not result.aborted
    assert result.reward == pytest.approx(0.03 / (0.3 * 1.0))
    # the harness's start tick has no controller state, so no pitch yet
    assert seconds_of(fb[0].elapsed) == 0.0 and math.isnan(fb[0].pitch)
    assert fb[0].distance == 0.0
    assert [seconds_of(f.elapsed) for f in fb[1:]] == pytest.approx([0.101, 0.201, 0.301])
    assert [f.distance for f in fb[1:]] == pytest.approx([0.01, 0.02, 0.03])
    assert [f.pitch for f in fb[1:]] == pytest.approx([0.1, 0.2, 0.3])
    assert twists.sent[-1] == 0.0 and 0.3 in twists.sent


def test_an_episode_goal_sets_speed_and_duration(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    twists = learner.cmd_pub = Twists()
    handle = GoalHandle(RunEpisode.Goal(duration=0.2, speed=0.5))
    t = {"now": 0.0}
    learner._now = lambda: t["now"]
    thread = threading.Thread(target=lambda: t.update(result=run_episode(learner,
                                                                         handle=handle)))
    thread.start()
    while not twists.sent:                # driving: the episode has read its start time
        thread.join(0.001)
    learner._on_odom(odometry(0.05))
    t["now"] = 0.15                       # within 0.2 s: still driving
    thread.join(0.1)
    assert thread.is_alive()
    t["now"] = 1e6
    thread.join(60.0)
    assert t["result"].success
    assert t["result"].reward == pytest.approx(0.05 / (0.5 * 0.2))
    assert 0.5 in twists.sent and twists.sent[-1] == 0.0


@pytest.mark.parametrize("goal, match", [
    (RunEpisode.Goal(speed=5.0), "speed=5.0 is above its maximum"),
    (RunEpisode.Goal(duration=-1.0), "duration=-1.0 is below its minimum"),
    (RunEpisode.Goal(duration=math.nan), "duration must be finite"),
])
def test_a_goal_out_of_range_is_refused_before_the_rover_moves(learner, goal, match):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    twists = learner.cmd_pub = Twists()
    result = run_episode(learner, goal)
    assert not result.success and match in result.message and not result.aborted
    assert twists.sent == [] and learner.learner.episodes == []


def test_cancelling_an_episode_goal_stops_the_rover_and_records_it_as_aborted(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    twists = learner.cmd_pub = Twists()
    episode = Episode(learner)
    other = GoalHandle(RunEpisode.Goal())   # a goal that is not the running one
    assert learner.cancel_episode(other) is not None
    episode.thread.join(0.2)
    assert episode.thread.is_alive(), "a cancel of another goal stopped the episode"
    learner._on_odom(odometry(0.02))
    episode.handle.is_cancel_requested = True      # as rclpy sets it once accepted
    from rclpy.action import CancelResponse
    assert learner.cancel_episode(episode.handle) == CancelResponse.ACCEPT
    result = episode.join()                  # ends without the clock moving
    assert episode.handle.state == "canceled"
    assert not result.success and result.aborted and "cancelled" in result.abort_reason
    assert twists.sent[-1] == 0.0
    (rec,) = learner.learner.episodes
    assert rec.aborted == result.abort_reason and rec.aborted.startswith("operator")
    assert result.episode_id == rec.episode_id and learner.learner.pending_real_episodes() == []
    again = run_episode(learner)              # the cancelled episode used up its candidate
    assert not again.success and "already has an episode" in again.message
    assert not again.aborted


def test_a_goal_cancelled_before_its_episode_starts_records_nothing(learner):
    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    twists = learner.cmd_pub = Twists()
    handle = GoalHandle(RunEpisode.Goal())
    handle.is_cancel_requested = True
    result = run_episode(learner, handle=handle)
    assert handle.state == "canceled" and not result.success and not result.aborted
    assert "before the rover moved" in result.message and "cancelled" in result.message
    assert twists.sent == [] and learner.learner.episodes == []
    assert run_episode(learner).success


def test_a_simulation_goal_out_of_range_is_refused(learner):
    result = learn_in_sim(learner, LearnInSim.Goal(samples=1))
    assert not result.success and "sim_samples=1 is below its minimum" in result.message
    assert result.iterations_done == 0 and not learner.service.lock.locked()


def test_a_full_disk_refuses_the_episode_keeps_the_node_up_and_it_resumes(learner,
                                                                        monkeypatch):
    """Was: ENOSPC from the state write escaped the executor and later goals got no
    answer. The goal is refused with the reason, nothing half-written is kept, and once
    the disk takes writes again the learner loads its committed state and goes on."""
    import errno

    from creps_ros.learning.store import LearnerStore

    def full(self, path, record):
        raise OSError(errno.ENOSPC, "No space left on device")

    learner._on_active(active_msg(ACTIVE))
    learner._on_odom(odometry(0.0))
    with monkeypatch.context() as m:
        m.setattr(LearnerStore, "append_jsonl", full)
        resp = run_episode(learner)
        assert not resp.success and "could not be written" in resp.message, resp.message
        assert "No space left on device" in resp.message
        assert learner.learner.failed is not None and learner.learner.episodes == []
    again = run_episode(learner)               # space is back: reloaded, recorded
    assert again.success, again.message
    assert learner.learner.failed is None and len(learner.learner.episodes) == 1
    assert len((learner.learner.store.episodes_path).read_text().splitlines()) == 1
