"""Verdicts the learner acts on: only the gate's (MAC over id and status), and a safe one
only with a certificate that verifies for the same candidate."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given

from creps_ros.common.wire import InputError
from creps_ros.safety.certificate import CertificateVerifier, issue_certificate
from creps_ros.safety.signing import (
    CheckedVerdict,
    VerdictFields,
    attach_certificate,
    check_verdict,
    sign_candidate,
    sign_verdict,
    verify_verdict,
)
from test.fuzz import FUZZ
from test.fuzz.typed import field_mutations, hostile_macs, hostile_strings

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
OMEGA = [0.1, 2.0, 0.3, 0.0, 0.0, -0.2]


def fields(cid: str, status: str, key: bytes = KEY) -> VerdictFields:
    return VerdictFields(cid, status, sign_verdict(key, cid, status))


def cert_for(cid: str, key: bytes = KEY, now: float = 100.0):
    return issue_certificate(key, OMEGA, candidate_id=cid, now=now, validity_s=60.0,
                             model_id="m")


def test_genuine_verdicts_are_read():
    v = CertificateVerifier(KEY)
    assert check_verdict(KEY, fields("c1", "unsafe"), None, v, 100.0).status == "unsafe"
    safe = check_verdict(KEY, fields("c1", "safe"), cert_for("c1"), v, 100.0)
    assert safe.status == "safe" and list(safe.certificate.omega) == OMEGA


@pytest.mark.parametrize("make, cert, why", [
    (lambda: VerdictFields("c1", "unsafe", ""), None, "mac"),                  # unsigned
    (lambda: fields("c1", "unsafe", key=OTHER), None, "does not match"),      # another key
    (lambda: VerdictFields("c1", "unsafe", sign_verdict(KEY, "c2", "unsafe")), None,
     "does not match"),                                                    # another candidate
    (lambda: dataclasses.replace(fields("c1", "rejected"), status="unsafe"), None,
     "does not match"),
    (lambda: fields("c1", "safe"), None, "without a certificate"),            # safe, no cert
    (lambda: fields("c1", "safe"), cert_for("c1", key=OTHER), "certificate"),
    (lambda: fields("c1", "safe"), cert_for("c9"), "another candidate"),
    (lambda: fields("c1", "safe"), cert_for("c1", now=0.0), "expired"),
    (lambda: dataclasses.replace(fields("c1", "unsafe"), status="[" * 10_000),
     None, "verdict status"),
    (lambda: VerdictFields("c" * 10_000, "unsafe", "0" * 64), None, "characters"),
    (lambda: dataclasses.replace(fields("c1", "unsafe"), mac="F" * 64), None, "mac"),
])
def test_forged_or_tampered_verdicts_are_refused(make, cert, why):
    with pytest.raises(InputError, match=why):
        check_verdict(KEY, make(), cert, CertificateVerifier(KEY), 100.0)


def test_a_replayed_safe_verdict_is_refused():
    v = CertificateVerifier(KEY)
    cert = cert_for("c1")
    check_verdict(KEY, fields("c1", "safe"), cert, v, 100.0)
    with pytest.raises(InputError, match="replayed"):
        check_verdict(KEY, fields("c1", "safe"), cert, v, 100.0)


def test_a_candidate_mac_is_no_verdict_mac():
    cand = sign_candidate(KEY, "c1", OMEGA)
    with pytest.raises(InputError, match="does not match"):
        check_verdict(KEY, VerdictFields("c1", "unsafe", cand.mac), None,
                      CertificateVerifier(KEY), 100.0)


def test_sign_candidate_refuses_non_finite_omega():
    with pytest.raises(ValueError):
        sign_candidate(KEY, "c1", [float("nan")] * 6)


@FUZZ
@given(field_mutations(fields("c1", "unsafe"), {
    "candidate_id": hostile_strings, "status": hostile_strings, "mac": hostile_macs}))
def test_hostile_verdict_fields_are_refused_with_input_error(f):
    try:
        checked = verify_verdict(KEY, f)
    except InputError:
        return
    # only a genuine one passes: the status and id the gate signed
    assert checked.status == f.status and f.mac == sign_verdict(KEY, f.candidate_id,
                                                                 f.status)


# ----------------------------------------------------------------- pairing


def test_a_certificate_of_another_candidate_never_completes_a_verdict():
    v = CertificateVerifier(KEY)
    with pytest.raises(InputError, match="another candidate"):
        attach_certificate(CheckedVerdict("c1", "safe", None),
                           v.verify(cert_for("c9"), 100.0))
