"""The request loop and its verdict desk, without ROS: resampling while unsafe, a safe
verdict counting only with its certificate (either order), activation, and every way a
request ends."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.candidate import Candidate
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.policy_request import VerdictDesk, request_policy
from creps_ros.learning.store import LearnerStore
from creps_ros.safety.certificate import Certificate
from creps_ros.safety.signing import CheckedVerdict

SETTINGS = CrepsSettings(epsilon=0.5, min_expected=(0.8, 0.9), n_samples=20)


@pytest.fixture
def learner(tmp_path) -> Learner:
    policy = LinearGaussianPolicy(np.zeros(6), 0.36 * np.eye(6))
    return Learner(LearnerStore(tmp_path), SETTINGS, policy, 0)


def certificate(cid: str, omega) -> Certificate:
    return Certificate(tuple(float(w) for w in omega), "safe", cid, 0.0, 60.0, "n", "m")


class Gate:
    """Answers each candidate at once on the sender's thread, as the gate and the
    controller would: ``statuses`` in turn (then safe), the certificate before or after
    the verdict, then the controller's active-policy report."""

    def __init__(self, desk: VerdictDesk, statuses=(), cert_first=False, activate=True,
                 answer=True, cert_omega=None) -> None:
        self.desk, self.statuses = desk, list(statuses)
        self.cert_first, self.activate, self.answer = cert_first, activate, answer
        self.cert_omega, self.sent = cert_omega, []

    def __call__(self, candidate: Candidate) -> None:
        cid, omega = candidate.id, candidate.omega
        self.sent.append((cid, omega))
        if not self.answer:
            return
        status = self.statuses.pop(0) if self.statuses else "safe"
        cert = certificate(cid, omega if self.cert_omega is None else self.cert_omega)
        checked = CheckedVerdict(cid, status, None)
        if status == "safe" and self.cert_first:
            assert self.desk.on_certificate(cert) is None
        problem = self.desk.on_verdict(checked, {"report": cid}, f"{status}: why")
        if status == "safe" and not self.cert_first:
            problem = self.desk.on_certificate(cert)
        if problem is None and status == "safe" and self.activate:
            assert self.desk.on_active(cid, omega) is None
        self.problem = problem


@pytest.mark.parametrize("cert_first", [False, True])
def test_unsafe_candidates_are_resampled_until_one_is_certified_and_active(learner,
                                                                           cert_first):
    desk = VerdictDesk()
    gate = Gate(desk, ["unsafe", "unsafe"], cert_first=cert_first)
    seen = []
    out = request_policy(learner, desk, gate, max_tries=5, verdict_timeout=5.0,
                         activation_timeout=5.0, progress=lambda a, c: seen.append(a))
    assert out.success and out.attempts == 3 and seen == [1, 2, 3]
    cid, omega = gate.sent[-1]
    assert out.candidate_id == cid and out.omega == tuple(omega)
    assert out.verdict.checked.status == "safe" and out.verdict.report == {"report": cid}
    assert desk.bound()[0].id == cid and desk.bound()[0].omega == tuple(omega)
    assert len({c for c, _ in gate.sent}) == 3       # a new wire id per candidate


def test_a_rejected_verdict_ends_the_request(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, ["rejected"]), 5, 5.0, 5.0)
    assert not out.success and out.attempts == 1 and "rejected" in out.message
    assert out.verdict.reason == "rejected: why"


def test_the_tries_run_out(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, ["unsafe"] * 3), 3, 5.0, 5.0)
    assert not out.success and out.message == "no safe candidate in 3 tries"
    assert out.attempts == 3 and out.verdict.checked.status == "unsafe"


def test_no_verdict_and_no_activation_end_the_request_with_the_reason(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, answer=False), 3, 0.05, 5.0)
    assert not out.success and "no verdict for" in out.message and out.verdict is None
    out = request_policy(learner, desk, Gate(desk, activate=False), 3, 5.0, 0.05)
    assert not out.success and "did not activate" in out.message


def test_a_certificate_for_another_omega_leaves_the_verdict_waiting(learner):
    desk = VerdictDesk()
    gate = Gate(desk, cert_omega=[9.0] * 6)
    out = request_policy(learner, desk, gate, 1, 0.05, 5.0)
    assert not out.success and "no verdict" in out.message
    assert gate.problem.startswith("certificate ignored")
    assert desk.bound() == (None, 0)


def test_answers_about_an_earlier_candidate_count_for_nothing(learner):
    desk = VerdictDesk()
    old = desk.issue(Candidate(0, 0, tuple([0.0] * 6))).id
    new = desk.issue(Candidate(0, 1, tuple([1.0] * 6))).id
    assert not desk.is_issued(old) and desk.is_issued(new)
    desk.on_verdict(CheckedVerdict(old, "safe", None), None, "safe")
    desk.on_certificate(certificate(old, [0.0] * 6))
    assert desk.pending() == {}
    assert desk.wait_verdict(new, 0.01) is None


def test_a_verdict_from_another_thread_wakes_the_wait(learner):
    desk = VerdictDesk()
    cid = desk.issue(Candidate(0, 0, tuple([0.0] * 6))).id
    timer = threading.Timer(0.05, lambda: desk.on_verdict(
        CheckedVerdict(cid, "unsafe", None), None, "unsafe"))
    timer.start()
    try:
        verdict = desk.wait_verdict(cid, 30.0)
    finally:
        timer.cancel()
    assert verdict is not None and verdict.checked.status == "unsafe"
    assert desk.pending() == {}    # taken
