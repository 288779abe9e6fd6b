"""Verdicts the learner acts on: only the gate's (MAC over id and status), and a safe one
only with a certificate that verifies for the same candidate."""

from __future__ import annotations

import json

import pytest

from creps_ros.common.wire import InputError
from creps_ros.safety.certificate import CertificateVerifier, issue
from creps_ros.safety.signing import check_verdict, sign_candidate, sign_verdict

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
OMEGA = [0.1, 2.0, 0.3, 0.0, 0.0, -0.2]


def fields(cid: str, status: str, key: bytes = KEY, cert: str | None = None) -> dict:
    out = {"status": json.dumps(status), "mac": json.dumps(sign_verdict(key, cid, status))}
    if cert is not None:
        out["certificate"] = json.dumps(cert)
    return out


def cert_for(cid: str, key: bytes = KEY, now: float = 100.0) -> str:
    return issue(key, OMEGA, candidate_id=cid, now=now, validity_s=60.0, model_id="m")


def test_genuine_verdicts_are_read():
    v = CertificateVerifier(KEY)
    assert check_verdict(KEY, "c1", fields("c1", "unsafe"), v, 100.0).status == "unsafe"
    safe = check_verdict(KEY, "c1", fields("c1", "safe", cert=cert_for("c1")), v, 100.0)
    assert safe.status == "safe" and list(safe.certificate.omega) == OMEGA


@pytest.mark.parametrize("make, why", [
    (lambda: {"status": json.dumps("unsafe")}, "mac"),                       # unsigned
    (lambda: fields("c1", "unsafe", key=OTHER), "does not match"),          # another key
    (lambda: fields("c2", "unsafe"), "does not match"),                     # another candidate
    (lambda: {**fields("c1", "rejected"), "status": json.dumps("unsafe")}, "does not match"),
    (lambda: fields("c1", "safe"), "certificate"),                          # safe, no cert
    (lambda: fields("c1", "safe", cert=cert_for("c1", key=OTHER)), "certificate"),
    (lambda: fields("c1", "safe", cert=cert_for("c9")), "another candidate"),
    (lambda: fields("c1", "safe", cert=cert_for("c1", now=0.0)), "expired"),
    (lambda: {**fields("c1", "unsafe"), "status": "[" * 10_000}, "verdict status"),
])
def test_forged_or_tampered_verdicts_are_refused(make, why):
    with pytest.raises(InputError, match=why):
        check_verdict(KEY, "c1", make(), CertificateVerifier(KEY), 100.0)


def test_a_replayed_safe_verdict_is_refused():
    v = CertificateVerifier(KEY)
    f = fields("c1", "safe", cert=cert_for("c1"))
    check_verdict(KEY, "c1", f, v, 100.0)
    with pytest.raises(InputError, match="replayed"):
        check_verdict(KEY, "c1", f, v, 100.0)


def test_a_candidate_mac_is_no_verdict_mac():
    cand = json.loads(sign_candidate(KEY, "c1", OMEGA))
    forged = {"status": json.dumps("unsafe"), "mac": json.dumps(cand["mac"])}
    with pytest.raises(InputError, match="does not match"):
        check_verdict(KEY, "c1", forged, CertificateVerifier(KEY), 100.0)


def test_sign_candidate_refuses_non_finite_omega():
    with pytest.raises(ValueError):
        sign_candidate(KEY, "c1", [float("nan")] * 6)
