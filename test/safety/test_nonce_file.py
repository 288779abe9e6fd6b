"""Seen nonces persisted: a certificate captured before a verifier restart is refused
after it (was: the memory lived in the process, so a restarted controller accepted a
replay within the 120 s validity)."""

from __future__ import annotations

import errno
import json

import pytest

from creps_ros.safety.certificate import (
    CertificateError,
    CertificateVerifier,
    NonceFileError,
    issue,
)

KEY = bytes(range(32))
OMEGA = [0.1, 2.0, 0.3, 0.0, 0.0, -0.2]


def cert(now: float, validity: float = 120.0, cid: str = "c1") -> str:
    return issue(KEY, OMEGA, candidate_id=cid, now=now, validity_s=validity, model_id="m")


def test_a_certificate_is_refused_again_after_a_restart(tmp_path):
    path = tmp_path / "nonces.json"
    wire = cert(100.0)
    CertificateVerifier(KEY, nonce_file=path).verify(wire, now=101.0)
    restarted = CertificateVerifier(KEY, nonce_file=path)
    assert restarted.remembered == 1
    with pytest.raises(CertificateError) as info:
        restarted.verify(wire, now=150.0)
    assert info.value.reason == "replayed"
    # without the file (the earlier behaviour) the replay would have been accepted
    assert CertificateVerifier(KEY).verify(wire, now=150.0).candidate_id == "c1"


def test_entries_expire_with_their_certificates(tmp_path):
    path = tmp_path / "nonces.json"
    v = CertificateVerifier(KEY, nonce_file=path)
    v.verify(cert(100.0, validity=10.0, cid="old"), now=100.0)
    v.verify(cert(200.0, validity=10.0, cid="new"), now=200.0)   # "old" expired at 110
    stored = json.loads(path.read_text())["nonces"]
    assert len(stored) == 1
    assert CertificateVerifier(KEY, nonce_file=path).remembered == 1


def test_no_file_yet_is_an_empty_memory_and_the_file_is_written_atomically(tmp_path):
    path = tmp_path / "sub" / "nonces.json"
    v = CertificateVerifier(KEY, nonce_file=path)
    assert v.remembered == 0 and not path.exists()
    v.verify(cert(100.0), now=100.0)
    assert path.exists()
    assert [p.name for p in path.parent.iterdir()] == ["nonces.json"]  # no temporary left


@pytest.mark.parametrize("text", ["", "{", "[]", json.dumps({"format": "x", "version": 1,
                                                            "nonces": {}}),
                                  json.dumps({"format": "creps_ros.seen_nonces", "version": 1,
                                              "nonces": {"n": "not a float"}}),
                                  "[" * 100_000])
def test_an_unreadable_nonce_file_stops_the_start_naming_the_file(tmp_path, text):
    path = tmp_path / "nonces.json"
    path.write_text(text)
    with pytest.raises(NonceFileError, match="nonces.json"):
        CertificateVerifier(KEY, nonce_file=path)


def test_a_nonce_that_cannot_be_recorded_refuses_the_certificate(tmp_path, monkeypatch):
    import creps_ros.safety.certificate as certificate

    def disk_full(path, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    v = CertificateVerifier(KEY, nonce_file=tmp_path / "nonces.json")
    monkeypatch.setattr(certificate, "atomic_write_text", disk_full)
    with pytest.raises(CertificateError) as info:
        v.verify(cert(100.0), now=100.0)
    assert info.value.reason == "nonce_store" and "No space" in str(info.value)
    assert v.remembered == 0
    monkeypatch.undo()                                       # the disk has room again
    assert v.verify(cert(100.0, cid="c2"), now=100.0).candidate_id == "c2"
