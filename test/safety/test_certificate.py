"""Certificates: genuine accepted; forged, tampered, expired, replayed rejected."""

from __future__ import annotations

import json
import os

import pytest

from creps_ros.safety.certificate import (
    CertificateError,
    CertificateVerifier,
    KeyFileError,
    generate_key_file,
    issue,
    load_key,
)

OMEGA = [0.1, -2.0, 0.45, 0.0, 1.5, -0.2]


@pytest.fixture
def key(tmp_path):
    return load_key(generate_key_file(tmp_path / "gate.key"))


def test_genuine_certificate_is_accepted_with_exact_parameters(key):
    wire = issue(key, OMEGA, candidate_id="c1", now=100.0, validity_s=30.0, model_id="m")
    cert = CertificateVerifier(key).verify(wire, now=101.0)
    assert list(cert.omega) == OMEGA  # bit-exact via float.hex
    assert cert.candidate_id == "c1" and cert.verdict == "safe"


def test_forged_with_another_key_is_rejected(key, tmp_path):
    other = load_key(generate_key_file(tmp_path / "attacker.key"))
    wire = issue(other, OMEGA, candidate_id="c1", now=0.0, validity_s=30.0, model_id="m")
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(key).verify(wire, now=1.0)
    assert err.value.reason == "bad_mac"


@pytest.mark.parametrize("field, value", [
    ("omega", [float(v).hex() for v in [5.0, 0, 0, 0, 0, 0]]),
    ("expires_at", (1e9).hex()),
    ("verdict", "safe "),
    ("candidate_id", "c2"),
])
def test_tampered_payload_is_rejected(key, field, value):
    doc = json.loads(issue(key, OMEGA, candidate_id="c1", now=0.0, validity_s=30.0,
                           model_id="m"))
    doc["payload"][field] = value
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(key).verify(json.dumps(doc), now=1.0)
    assert err.value.reason == "bad_mac"


def test_replayed_certificate_is_rejected_and_memory_is_bounded(key):
    verifier = CertificateVerifier(key)
    wire = issue(key, OMEGA, candidate_id="c1", now=0.0, validity_s=10.0, model_id="m")
    verifier.verify(wire, now=1.0)
    with pytest.raises(CertificateError) as err:
        verifier.verify(wire, now=2.0)
    assert err.value.reason == "replayed"
    # after expiry the nonce is forgotten, but the certificate is then expired anyway
    with pytest.raises(CertificateError) as err:
        verifier.verify(wire, now=11.0)
    assert err.value.reason == "expired"
    fresh = issue(key, OMEGA, candidate_id="c2", now=20.0, validity_s=10.0, model_id="m")
    verifier.verify(fresh, now=20.5)
    assert verifier.remembered == 1


def test_expired_and_future_certificates_are_rejected(key):
    verifier = CertificateVerifier(key, max_clock_skew_s=0.5)
    old = issue(key, OMEGA, candidate_id="c", now=0.0, validity_s=5.0, model_id="m")
    with pytest.raises(CertificateError, match="expired"):
        verifier.verify(old, now=5.1)
    future = issue(key, OMEGA, candidate_id="c", now=100.0, validity_s=5.0, model_id="m")
    with pytest.raises(CertificateError, match="not_yet_valid"):
        verifier.verify(future, now=98.0)


def test_unsafe_verdict_is_never_accepted(key):
    wire = issue(key, OMEGA, candidate_id="c", now=0.0, validity_s=5.0, model_id="m",
                 verdict="unsafe")
    with pytest.raises(CertificateError, match="not_safe"):
        CertificateVerifier(key).verify(wire, now=1.0)


@pytest.mark.parametrize("wire", ["", "{}", "[1,2]", '{"payload": 3, "mac": "x"}', "garbage"])
def test_malformed_input_is_rejected_with_a_reason(key, wire):
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(key).verify(wire, now=0.0)
    assert err.value.reason in ("malformed", "bad_mac")


def test_key_file_permissions_are_enforced(tmp_path):
    path = generate_key_file(tmp_path / "k")
    assert (os.stat(path).st_mode & 0o777) == 0o600
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="owner only"):
        load_key(path)
    short = tmp_path / "short"
    short.write_text("abcd")
    os.chmod(short, 0o600)
    with pytest.raises(KeyFileError, match="bytes"):
        load_key(short)
    with pytest.raises(KeyFileError, match="not found"):
        load_key(tmp_path / "missing")
    with pytest.raises(FileExistsError):
        generate_key_file(path)


def test_malformed_omega_cannot_be_signed(key):
    with pytest.raises(ValueError):
        issue(key, [0.0] * 5, candidate_id="c", now=0.0, validity_s=1.0, model_id="m")
