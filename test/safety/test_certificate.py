"""Certificates: genuine accepted; forged, tampered, expired, replayed rejected."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from creps_ros.safety.certificate import (
    MAX_CERTIFICATE_BYTES,
    CertificateError,
    CertificateVerifier,
    KeyFileError,
    SignedCertificate,
    generate_key_file,
    issue,
    issue_certificate,
    load_key,
)
from creps_ros.safety.mac import mac_of
from test.fuzz import FUZZ, hostile_texts, json_values, mutations
from test.fuzz.typed import (
    field_mutations,
    hostile_floats,
    hostile_macs,
    hostile_strings,
    hostile_vectors,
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


# ----------------------------------------------------------------------------- hostile input


def _signed(key: bytes, payload: dict) -> str:
    """A wire string with a valid MAC over any payload (what a key holder could send)."""
    return json.dumps({"payload": payload, "mac": mac_of(key, payload)})


def test_non_ascii_mac_is_malformed_not_a_type_error(key):
    good = json.loads(issue(key, OMEGA, candidate_id="c", now=0.0, validity_s=9.0,
                            model_id="m"))
    for mac in ("é" * 64, "\u0663" * 64, "A" * 64, good["mac"][:-1]):
        with pytest.raises(CertificateError) as err:
            CertificateVerifier(key).verify(json.dumps({"payload": good["payload"], "mac": mac}),
                                            now=1.0)
        assert err.value.reason == "malformed"


@pytest.mark.parametrize("wire", [
    "[" * 100_000 + "]" * 100_000,                       # RecursionError in json
    '{"payload": {"omega": ' + "1" * 5000 + '}, "mac": "00"}',   # ValueError (int digits)
    '{"payload": {"omega": [' + "1" * 4000 + ']}, "mac": "00"}',
    " " * (MAX_CERTIFICATE_BYTES + 1),
])
def test_deep_huge_and_oversized_certificates_are_malformed(key, wire):
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(key).verify(wire, now=0.0)
    assert err.value.reason == "malformed"


@pytest.mark.parametrize("field, value", [
    ("omega", ["0x1p99999"] * 6),          # OverflowError in float.fromhex
    ("omega", [1.0] * 6), ("omega", "abc"), ("issued_at", "nan"), ("expires_at", "inf"),
    ("candidate_id", {"a": [1]}), ("nonce", "n" * 500), ("verdict", None),
])
def test_a_signed_payload_with_bad_fields_is_malformed(key, field, value):
    payload = json.loads(issue(key, OMEGA, candidate_id="c", now=0.0, validity_s=9.0,
                               model_id="m"))["payload"]
    payload[field] = value
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(key).verify(_signed(key, payload), now=1.0)
    assert err.value.reason == "malformed"


@FUZZ
@given(st.one_of(hostile_texts,
                 json_values.map(lambda v: json.dumps({"payload": v, "mac": "0" * 64}))))
def test_any_text_verifies_or_raises_certificate_error(text):
    try:
        CertificateVerifier(bytes(range(32))).verify(text, now=1.0)
    except CertificateError:
        return
    raise AssertionError("an unsigned text verified")


_PAYLOAD = json.loads(issue(bytes(range(32)), OMEGA, candidate_id="c", now=0.0,
                            validity_s=9.0, model_id="m"))["payload"]


@FUZZ
@given(mutations(_PAYLOAD))
def test_any_signed_payload_verifies_or_raises_certificate_error(payload):
    key = bytes(range(32))
    try:
        cert = CertificateVerifier(key).verify(_signed(key, payload), now=1.0)
    except CertificateError:
        return
    assert len(cert.omega) == 6 and all(math.isfinite(v) for v in cert.omega)
    assert cert.issued_at <= 1.0 + 1.0 and cert.expires_at >= 1.0  # skew 1 s, now 1 s


# ----------------------------------------------------------------------------- the fields form
# (what the Certificate message carries: creps_ros.nodes.safety_messages converts)

_KEY = bytes(range(32))


def _fields(key: bytes = _KEY, **kw) -> SignedCertificate:
    args = {"candidate_id": "c1", "now": 100.0, "validity_s": 30.0, "model_id": "m", **kw}
    return issue_certificate(key, OMEGA, **args)


def test_the_fields_form_verifies_exactly_and_has_the_wire_forms_mac():
    signed = _fields()
    cert = CertificateVerifier(_KEY).verify(signed, now=101.0)
    assert list(cert.omega) == OMEGA and cert.candidate_id == "c1"
    wire = json.loads(signed.wire())                  # the same payload, the same MAC
    assert wire["mac"] == signed.mac == mac_of(_KEY, cert.payload())
    assert CertificateVerifier(_KEY).verify(signed.wire(), now=101.0) == cert
    assert SignedCertificate.from_dict(json.loads(json.dumps(signed.as_dict()))) == signed


def test_a_certificate_is_replayed_in_either_form():
    v = CertificateVerifier(_KEY)
    signed = _fields()
    v.verify(signed, now=101.0)
    for again in (signed, signed.wire()):
        with pytest.raises(CertificateError) as err:
            v.verify(again, now=102.0)
        assert err.value.reason == "replayed"


@pytest.mark.parametrize("field, value", [
    ("omega", (*OMEGA[:5], math.nextafter(OMEGA[5], 0.0))),   # the last bit of one value
    ("omega", (5.0, 0, 0, 0, 0, 0)),
    ("expires_at", 1e9), ("issued_at", 99.0), ("verdict", "safe "),
    ("candidate_id", "c2"), ("nonce", "0" * 32), ("model_id", "other"),
])
def test_tampered_fields_are_rejected(field, value):
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(_KEY).verify(dataclasses.replace(_fields(), **{field: value}),
                                         now=101.0)
    assert err.value.reason == "bad_mac"


@pytest.mark.parametrize("field, value", [
    ("omega", [float("nan")] * 6), ("omega", [*OMEGA[:5], float("inf")]), ("omega", OMEGA[:5]),
    ("omega", "abc"), ("issued_at", float("nan")), ("expires_at", float("inf")),
    ("expires_at", "130"), ("candidate_id", "c" * 129), ("nonce", "n" * 100_000),
    ("model_id", None), ("verdict", 1), ("format", "creps_ros.candidate"), ("version", 2),
    ("mac", ""), ("mac", "A" * 64), ("mac", "0" * 65), ("mac", "é" * 64), ("mac", "0" * 10**6),
])
def test_fields_that_are_not_finite_too_long_or_foreign_are_malformed(field, value):
    """Checked before the MAC: a NaN, an oversized string, another format or a MAC
    that is not 64 lowercase hex digits never gets that far."""
    signed = dataclasses.replace(_fields(), **{field: value})
    with pytest.raises(CertificateError) as err:
        CertificateVerifier(_KEY).verify(signed, now=101.0)
    assert err.value.reason == "malformed"


def test_a_key_holder_cannot_sign_non_finite_fields_into_a_valid_certificate():
    """Even with the right MAC over it, a payload whose fields do not read is malformed
    (the MAC form needs finite floats: a NaN has no canonical payload)."""
    for field, value in (("issued_at", float("nan")), ("omega", [float("inf")] * 6)):
        signed = dataclasses.replace(_fields(), **{field: value}, mac="0" * 64)
        with pytest.raises(CertificateError) as err:
            CertificateVerifier(_KEY).verify(signed, now=101.0)
        assert err.value.reason == "malformed"


_GOOD_FIELDS = _fields()


@FUZZ
@given(field_mutations(_GOOD_FIELDS, {
    "omega": hostile_vectors, "issued_at": hostile_floats, "expires_at": hostile_floats,
    "candidate_id": hostile_strings, "nonce": hostile_strings, "model_id": hostile_strings,
    "verdict": hostile_strings, "format": hostile_strings, "mac": hostile_macs}))
def test_hostile_certificate_fields_verify_only_unchanged(signed):
    try:
        cert = CertificateVerifier(_KEY).verify(signed, now=101.0)
    except CertificateError:
        return
    assert cert == _GOOD_FIELDS.certificate()   # only the genuine one (a no-op mutation)


@pytest.mark.parametrize("content, mode, match", [
    (b"\xff\xfe binary", 0o600, "is not hex text"),
    (None, 0o000, "its owner must be able to read it"),
    (b"ab" * 5000, 0o600, "more than a key file holds"),
])
def test_a_bad_key_file_is_refused_naming_it(tmp_path, content, mode, match):
    """Was: a binary key raised UnicodeDecodeError naming no file; as root a mode-000 key
    was read (only group and other bits were checked)."""
    import os

    path = tmp_path / "gate.key"
    if content is None:
        generate_key_file(path)
    else:
        path.write_bytes(content)
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=match) as info:
        load_key(path)
    assert str(path) in str(info.value)
