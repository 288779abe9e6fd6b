"""The request loop and its verdict desk, without ROS: resampling while unsafe, a safe
verdict counting only with a certificate of the issued candidate, activation from
another thread, and every way a request ends."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from creps_ros.core.gaussian import LinearGaussianPolicy
from creps_ros.core.search import CrepsSettings
from creps_ros.learning.candidate import Candidate
from creps_ros.learning.learner_state import Learner
from creps_ros.learning.policy_request import Verdict, VerdictDesk, request_policy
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
    """Judges each candidate at once, as the gate's action would: ``statuses`` in turn
    (then safe), a safe one with its certificate; then the controller reports the
    certified candidate active (from another thread, as its topic would)."""

    def __init__(self, desk: VerdictDesk, statuses=(), activate=True, answer=True,
                 cert_omega=None, cert_id=None) -> None:
        self.desk, self.statuses = desk, list(statuses)
        self.activate, self.answer = activate, answer
        self.cert_omega, self.cert_id, self.sent = cert_omega, cert_id, []

    def __call__(self, candidate: Candidate) -> Verdict | str:
        cid, omega = candidate.id, candidate.omega
        self.sent.append((cid, omega))
        if not self.answer:
            return f"no verdict for {cid} within 0.05 s"
        status = self.statuses.pop(0) if self.statuses else "safe"
        cert = None
        if status == "safe":
            cert = certificate(self.cert_id or cid,
                               omega if self.cert_omega is None else self.cert_omega)
            if self.activate:
                threading.Timer(0.02, self.desk.on_active, (cid, omega)).start()
        return Verdict(CheckedVerdict(cid, status, cert), {"report": cid}, f"{status}: why")


def test_unsafe_candidates_are_resampled_until_one_is_certified_and_active(learner):
    desk = VerdictDesk()
    gate = Gate(desk, ["unsafe", "unsafe"])
    seen = []
    out = request_policy(learner, desk, gate, max_tries=5, activation_timeout=5.0,
                         progress=lambda a, c: seen.append(a))
    assert out.success and out.attempts == 3 and seen == [1, 2, 3]
    cid, omega = gate.sent[-1]
    assert out.candidate_id == cid and out.omega == tuple(omega)
    assert out.verdict.checked.status == "safe" and out.verdict.report == {"report": cid}
    assert desk.bound()[0].id == cid and desk.bound()[0].omega == tuple(omega)
    assert len({c for c, _ in gate.sent}) == 3       # a new wire id per candidate


def test_a_rejected_verdict_ends_the_request(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, ["rejected"]), 5, 5.0)
    assert not out.success and out.attempts == 1 and "rejected" in out.message
    assert out.verdict.reason == "rejected: why"


def test_the_tries_run_out(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, ["unsafe"] * 3), 3, 5.0)
    assert not out.success and out.message == "no safe candidate in 3 tries"
    assert out.attempts == 3 and out.verdict.checked.status == "unsafe"


def test_no_verdict_and_no_activation_end_the_request_with_the_reason(learner):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, answer=False), 3, 5.0)
    assert not out.success and "no verdict for" in out.message and out.verdict is None
    out = request_policy(learner, desk, Gate(desk, activate=False), 3, 0.05)
    assert not out.success and "did not activate" in out.message


@pytest.mark.parametrize("change", [{"cert_omega": [9.0] * 6}, {"cert_id": "it0-c0-other"}])
def test_a_certificate_for_another_omega_or_candidate_binds_nothing(learner, change):
    desk = VerdictDesk()
    out = request_policy(learner, desk, Gate(desk, **change), 1, 0.2)
    assert not out.success and out.message.startswith("certificate refused")
    assert desk.bound() == (None, 0)


def test_a_verdict_about_an_earlier_candidate_counts_for_nothing(learner):
    desk = VerdictDesk()
    old = desk.issue(Candidate(0, 0, tuple([0.0] * 6)))
    new = desk.issue(Candidate(0, 1, tuple([1.0] * 6)))
    verdict = Verdict(CheckedVerdict(old.id, "safe", certificate(old.id, old.omega)), None,
                      "safe")
    assert "not being requested" in desk.on_verdict(verdict)
    assert not desk.binding.is_certified(old.id) and not desk.binding.is_certified(new.id)
    assert desk.on_active(old.id, old.omega) is not None and desk.bound() == (None, 0)


def test_an_activation_from_another_thread_wakes_the_wait(learner):
    desk = VerdictDesk()
    cand = desk.issue(Candidate(0, 0, tuple([0.0] * 6)))
    assert desk.on_verdict(Verdict(CheckedVerdict(
        cand.id, "safe", certificate(cand.id, cand.omega)), None, "safe")) is None
    timer = threading.Timer(0.05, desk.on_active, (cand.id, cand.omega))
    timer.start()
    try:
        assert desk.wait_bound(cand.id, 30.0)
    finally:
        timer.cancel()
    assert desk.bound()[0] == cand
