"""Safety gate logic: one verdict per candidate, bounded queue, certify only safe ones,
and only candidates the learner signed."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from hypothesis import given

from creps_ros.common.wire import InputError
from creps_ros.safety.certificate import CertificateVerifier
from creps_ros.safety.gate import Evaluation, SafetyGate, _best_effort_id, parse_candidate
from creps_ros.safety.signing import CandidateAuthError, SignedCandidate, sign_candidate
from test.fuzz import FUZZ
from test.fuzz.typed import (
    field_mutations,
    hostile_floats,
    hostile_macs,
    hostile_strings,
    hostile_vectors,
)

KEY = bytes(range(32))


def fake_sim(omega: np.ndarray, progress=None) -> Evaluation:
    """Stand-in for the cautious simulator: 'unsafe' when the front bias is above 1."""
    if omega[2] > 1.0:
        return Evaluation(False, 0.3, (0.0, 1.0), "friction_low", "tip_over")
    return Evaluation(True, 0.9, (1.0, 1.0), margins={"hit": 0.5})


def make_gate(evaluate=fake_sim, max_queue=8):
    verdicts, done = [], threading.Event()

    def on_verdict(v):
        verdicts.append(v)
        done.set()

    gate = SafetyGate(evaluate, KEY, model_id="test", clock=time.time, max_queue=max_queue,
                      on_verdict=on_verdict)
    return gate, verdicts


def wait_for(verdicts, n, timeout=10.0):
    end = time.time() + timeout
    while len(verdicts) < n and time.time() < end:
        time.sleep(0.01)
    assert len(verdicts) >= n


def cand(cid, bias=0.2, key=KEY):
    return sign_candidate(key, cid, [0, 3, bias, 0, 0, 0])


def test_safe_candidate_gets_a_valid_certificate_and_unsafe_none():
    gate, verdicts = make_gate()
    gate.submit(cand("a"))
    gate.submit(cand("b", bias=1.5))
    wait_for(verdicts, 2)
    by_id = {v.candidate_id: v for v in verdicts}
    assert by_id["a"].status == "safe"
    cert = CertificateVerifier(KEY).verify(by_id["a"].certificate, now=time.time())
    assert list(cert.omega) == [0, 3, 0.2, 0, 0, 0] and cert.candidate_id == "a"
    assert by_id["b"].status == "unsafe" and by_id["b"].certificate is None
    assert "tip_over" in by_id["b"].reason and "friction_low" in by_id["b"].reason
    gate.close()


@pytest.mark.parametrize("omega", [[1, 2], [0] * 5 + [float("nan")], [0] * 7, [],
                                   [float("inf")] * 6, [0] * 5 + [-float("inf")]])
def test_malformed_candidates_are_rejected_with_a_reason(omega):
    gate, verdicts = make_gate()
    gate.submit(dataclasses.replace(cand("x"), omega=omega))
    wait_for(verdicts, 1)
    assert verdicts[0].status == "rejected" and "malformed" in verdicts[0].reason
    assert "omega" in verdicts[0].reason and verdicts[0].candidate_id == "x"
    gate.close()


def test_burst_is_bounded_and_every_candidate_gets_a_verdict():
    release = threading.Event()

    def slow(omega, progress=None):
        release.wait(5.0)
        return fake_sim(omega)

    gate, verdicts = make_gate(slow, max_queue=3)
    for i in range(20):
        gate.submit(cand(f"c{i}"))
    assert gate.queue_length <= 3
    time.sleep(0.2)
    rejected = [v for v in verdicts if v.status == "rejected"]
    assert len(rejected) >= 20 - 3 - 1 and all("queue full" in v.reason for v in rejected)
    release.set()
    wait_for(verdicts, 20)
    assert sorted(v.candidate_id for v in verdicts) == sorted(f"c{i}" for i in range(20))
    gate.close()


def test_evaluation_error_never_certifies():
    def broken(omega, progress=None):
        raise RuntimeError("pybullet died")

    gate, verdicts = make_gate(broken)
    gate.submit(cand("a"))
    wait_for(verdicts, 1)
    assert verdicts[0].status == "rejected" and verdicts[0].certificate is None
    assert "pybullet died" in verdicts[0].reason
    gate.close()


# ----------------------------------------------------------------------------- hostile input


@pytest.mark.parametrize("candidate, cid, why", [
    (dataclasses.replace(cand("x"), candidate_id="c" * 5000), "unknown", "characters"),
    (dataclasses.replace(cand("x"), candidate_id="c" * 129), "unknown", "characters"),
    (dataclasses.replace(cand("ovf"), omega=[1e308 * 10, 0, 0, 0, 0, 0]), "ovf", "finite"),
    (dataclasses.replace(cand("nan"), omega=[float("nan")] * 6), "nan", "finite"),
    (dataclasses.replace(cand("x"), candidate_id=None), "unknown", "string"),
    ("not a candidate", "unknown", "SignedCandidate"),
])
def test_oversized_or_non_finite_candidates_get_one_rejected_verdict(candidate, cid, why):
    gate, verdicts = make_gate()
    gate.submit(candidate)                 # returns, never raises
    wait_for(verdicts, 1)
    assert len(verdicts) == 1 and verdicts[0].status == "rejected"
    assert verdicts[0].candidate_id == cid and "malformed" in verdicts[0].reason
    assert why in verdicts[0].reason
    gate.close()


@FUZZ
@given(field_mutations(cand("c1"), {"candidate_id": hostile_strings,
                                    "omega": hostile_vectors, "mac": hostile_macs,
                                    "iteration": hostile_floats}))
def test_parse_candidate_returns_a_valid_candidate_or_raises_input_error(candidate):
    try:
        cid, omega = parse_candidate(candidate, KEY)
    except InputError:
        assert isinstance(_best_effort_id(candidate), str)
        return
    assert isinstance(cid, str) and len(cid) <= 128
    assert omega.shape == (6,) and np.all(np.isfinite(omega))
    # the MAC covers id and omega, not the iteration: only those two are as signed
    assert cid == "c1" and omega.tolist() == [0, 3, 0.2, 0, 0, 0]


# ----------------------------------------------------------------------------- authentication


def signed(cid="c1", omega=(0, 3, 0.2, 0, 0, 0), key=KEY) -> SignedCandidate:
    return sign_candidate(key, cid, omega)


def _with(**changes) -> SignedCandidate:
    return dataclasses.replace(signed(), **changes)


@pytest.mark.parametrize("doc, why", [
    (_with(mac=""), "unsigned"),
    (signed(key=bytes(range(1, 33))), "does not match"),
    (_with(omega=[0, 3, 0.2, 0, 0, 1e-9]), "does not match"),
    (_with(omega=[9, 9, 9, 9, 9, 9]), "does not match"),
    (_with(candidate_id="c2"), "does not match"),
    (_with(mac="00" * 32), "does not match"),
    (_with(mac="not hex"), "64 lowercase hex"),
    (_with(mac=signed().mac.upper()), "64 lowercase hex"),
    (_with(mac="0" * 10_000), "64 lowercase hex"),
    (_with(mac=5), "64 lowercase hex"),
])
def test_unsigned_wrongly_signed_or_tampered_candidates_are_rejected(doc, why):
    """Was: the gate evaluated and certified candidates from any process on the domain."""
    with pytest.raises(CandidateAuthError, match=why):
        parse_candidate(doc, KEY)
    gate, verdicts = make_gate()
    gate.submit(doc)
    wait_for(verdicts, 1)
    assert len(verdicts) == 1 and verdicts[0].status == "rejected"
    assert verdicts[0].certificate is None and verdicts[0].omega is None
    assert verdicts[0].reason.startswith("unauthenticated candidate:") and why in \
        verdicts[0].reason
    assert verdicts[0].candidate_id == doc.candidate_id      # the sender learns why
    gate.close()


def test_an_unsigned_candidate_gets_a_clear_reason():
    with pytest.raises(CandidateAuthError, match="unsigned") as info:
        parse_candidate(SignedCandidate("it0-c0", [0.0] * 6, ""), KEY)
    assert "key_file" in str(info.value)


def test_a_signed_candidate_is_exact_and_a_resent_one_gets_its_verdict_again():
    """A candidate sent again (a learner retrying, or a captured one replayed) is not
    evaluated again and earns nothing new: the same verdict, the same certificate, and
    nothing for on_verdict (the node publishes only what on_verdict hears)."""
    omega = [0.1, 2.0000000000000004, 0.3, -0.0, 1e-300, 0.2]
    cid, parsed = parse_candidate(sign_candidate(KEY, "it3-c7-ab", omega), KEY)
    assert cid == "it3-c7-ab" and parsed.tolist() == omega       # bit-exact
    calls = []

    def counted(om, progress=None):
        calls.append(om)
        return fake_sim(om)

    gate, verdicts = make_gate(counted)
    first, again = [], []
    gate.submit(cand("a"), first.append)
    wait_for(first, 1)
    gate.submit(cand("a"), again.append)        # the same signed message, sent again
    wait_for(again, 1)
    assert again == first and again[0].certificate is first[0].certificate
    assert len(calls) == 1 and len(verdicts) == 1
    gate.close()


def test_every_submission_gets_one_reply_and_a_duplicate_waits_for_the_same_evaluation():
    release = threading.Event()
    calls = []

    def slow(omega, progress=None):
        calls.append(omega)
        release.wait(5.0)
        return fake_sim(omega)

    gate, verdicts = make_gate(slow, max_queue=4)
    replies: dict[str, list] = {k: [] for k in ("a1", "a2", "b", "c")}
    gate.submit(cand("a"), replies["a1"].append)
    gate.submit(cand("a"), replies["a2"].append)     # while the first is being judged
    gate.submit(cand("b", bias=1.5), replies["b"].append)
    gate.submit(cand("c", key=b"not the gate's key"), replies["c"].append)
    assert len(replies["c"]) == 1 and "unauthenticated" in replies["c"][0].reason
    release.set()
    for k in replies:
        wait_for(replies[k], 1)
    time.sleep(0.1)
    assert {k: len(v) for k, v in replies.items()} == {"a1": 1, "a2": 1, "b": 1, "c": 1}
    assert replies["a1"] == replies["a2"] and replies["a1"][0].status == "safe"
    assert replies["b"][0].status == "unsafe"
    assert len(calls) == 2                                # a once, b once
    assert sorted(v.candidate_id for v in verdicts) == ["a", "b", "c"]   # made once each
    gate.close()


def test_a_resent_safe_candidate_whose_certificate_expired_gets_no_certificate():
    """A safe candidate sent again after its certificate expired is rejected with the
    reason, and the gate issues no second certificate for it (a replay earns nothing);
    before expiry it gets the same certificate."""
    now = [1000.0]
    calls, verdicts = [], []

    def counted(om, progress=None):
        calls.append(om)
        return fake_sim(om)

    gate = SafetyGate(counted, KEY, model_id="test", clock=lambda: now[0],
                      validity_s=120.0, on_verdict=verdicts.append)
    first, before, after = [], [], []
    gate.submit(cand("a"), first.append)
    wait_for(first, 1)
    assert first[0].status == "safe" and first[0].certificate.expires_at == 1120.0
    now[0] = 1119.0
    gate.submit(cand("a"), before.append)
    assert before == first
    now[0] = 1150.0
    gate.submit(cand("a"), after.append)
    assert len(after) == 1 and after[0].status == "rejected"
    assert after[0].certificate is None
    assert "certificate expired 30.0 s ago" in after[0].reason
    assert "new candidate" in after[0].reason
    assert len(calls) == 1 and len(verdicts) == 1         # judged once, published once
    from creps_ros.safety.signing import sign_verdict
    assert after[0].mac == sign_verdict(KEY, "a", "rejected")   # the gate's own answer
    gate.close()


def test_the_same_id_with_another_omega_is_refused():
    gate, verdicts = make_gate()
    first, other = [], []
    gate.submit(cand("a"), first.append)
    wait_for(first, 1)
    gate.submit(cand("a", bias=0.4), other.append)       # signed, but another omega
    wait_for(other, 1)
    assert other[0].status == "rejected" and "another omega" in other[0].reason
    assert other[0].certificate is None
    gate.close()


def test_a_queued_candidate_can_be_withdrawn_and_one_being_judged_cannot():
    release, started = threading.Event(), threading.Event()
    calls = []

    def slow(omega, progress=None):
        calls.append(omega)
        started.set()
        release.wait(5.0)
        return fake_sim(omega)

    gate, verdicts = make_gate(slow)
    busy, queued = [], []
    busy_job = gate.submit(cand("a"), busy.append)
    assert started.wait(5.0)
    queued_job = gate.submit(cand("b"), queued.append)
    assert not gate.withdraw(busy_job, busy.append)       # being evaluated: it goes on
    assert gate.withdraw(queued_job, queued.append)
    assert gate.queue_length == 0
    release.set()
    wait_for(busy, 1)
    time.sleep(0.2)
    assert queued == [] and len(calls) == 1               # b never evaluated
    assert not gate.withdraw(queued_job, queued.append)   # nothing left to take back
    gate.close()


def test_progress_reports_the_queue_and_the_variants():
    release = threading.Event()

    def staged(omega, progress=None):
        release.wait(5.0)
        for k in range(1, 4):
            progress(k, 3)
        return fake_sim(omega)

    gate, _ = make_gate(staged)
    gate.rollouts = 3
    seen: dict[str, list] = {"a": [], "b": []}
    done: dict[str, list] = {"a": [], "b": []}
    for cid in ("a", "b"):
        gate.submit(cand(cid), done[cid].append,
                    lambda q, d, t, cid=cid: seen[cid].append((q, d, t)))
    release.set()
    wait_for(done["b"], 1)
    gate.close()
    assert seen["a"][0] in ((1, 0, 3), (0, 0, 3)) and seen["a"][-3:] == [(0, 1, 3),
                                                                          (0, 2, 3),
                                                                          (0, 3, 3)]
    assert (2, 0, 3) in seen["b"] or (1, 0, 3) in seen["b"]   # queued behind a
    assert seen["b"][-1] == (0, 3, 3)


def test_a_failed_evaluation_is_not_remembered():
    """An evaluation that failed (the simulator died) is not a judgement: the same
    candidate sent again is evaluated again."""
    attempts = []

    def flaky(omega, progress=None):
        attempts.append(omega)
        if len(attempts) == 1:
            raise RuntimeError("pybullet died")
        return fake_sim(omega)

    gate, _ = make_gate(flaky)
    first, second = [], []
    gate.submit(cand("a"), first.append)
    wait_for(first, 1)
    gate.submit(cand("a"), second.append)
    wait_for(second, 1)
    assert first[0].status == "rejected" and second[0].status == "safe"
    gate.close()


def test_every_verdict_leaves_the_gate_signed():
    """Safe, unsafe, malformed, unsigned and replayed candidates: each verdict carries the
    gate's MAC over its id and status, which the learner's check accepts (and a verdict
    whose status was changed fails)."""
    from creps_ros.safety.signing import VerdictFields, verify_verdict

    gate, _ = make_gate()
    verdicts: list = []
    gate.submit(cand("a"), verdicts.append)
    gate.submit(cand("b", bias=1.5), verdicts.append)
    gate.submit(SignedCandidate("c", (1.0, 2.0), "0" * 64), verdicts.append)
    gate.submit(cand("d", key=b"another key, not the gate's"), verdicts.append)
    wait_for(verdicts, 4)
    gate.submit(cand("a"), verdicts.append)
    wait_for(verdicts, 5)
    gate.close()
    assert {v.status for v in verdicts} == {"safe", "unsafe", "rejected"}
    for v in verdicts:
        fields = VerdictFields(v.candidate_id, str(v.status), v.mac)
        assert verify_verdict(KEY, fields).status == v.status
        other = "safe" if v.status != "safe" else "unsafe"
        with pytest.raises(InputError):
            verify_verdict(KEY, VerdictFields(v.candidate_id, other, v.mac))
