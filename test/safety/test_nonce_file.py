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


@pytest.mark.parametrize("persisted", [False, True])
def test_a_clock_stepped_forward_and_back_does_not_reopen_a_replay(tmp_path, persisted):
    """Was: certificate A's nonce was pruned once the clock passed its expiry (a jump
    forward, a newer certificate accepted), and with the clock back A was accepted again.
    Certificates older than the newest accepted one are refused, across a restart too."""
    path = tmp_path / "nonces.json" if persisted else None
    a, b = cert(100.0, cid="a"), cert(2000.0, cid="b")
    v = CertificateVerifier(KEY, nonce_file=path)
    v.verify(a, now=101.0)
    v.verify(b, now=2000.5)            # the clock jumped: a's nonce is pruned
    assert v.remembered == 1
    if persisted:
        v = CertificateVerifier(KEY, nonce_file=path)
    with pytest.raises(CertificateError) as info:
        v.verify(a, now=102.0)          # the clock back: a is valid by its window
    assert info.value.reason == "replayed" and "before the newest" in info.value.detail
    assert v.verify(cert(2001.0, cid="c"), now=2001.5).candidate_id == "c"


def test_a_nonce_file_of_an_older_version_without_the_newest_time_reads(tmp_path):
    path = tmp_path / "nonces.json"
    path.write_text(json.dumps({"format": "creps_ros.seen_nonces", "version": 1,
                                "nonces": {"ab" * 16: (500.0).hex()}}))
    v = CertificateVerifier(KEY, nonce_file=path)
    assert v.remembered == 1 and v.newest_issued == float("-inf")


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "huge"])
def test_a_nonce_file_that_is_no_regular_file_or_too_big_is_refused_unread(tmp_path, kind):
    """Was: read whole before any check: a FIFO hung the controller before it had any
    publisher, a link to /dev/zero grew it to 4 GB (MemoryError)."""
    import os

    path = tmp_path / "nonces.json"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev_zero":
        path.symlink_to("/dev/zero")
    else:
        with open(path, "wb") as fh:
            fh.truncate(100_000 * 128 + 1)
    with pytest.raises(NonceFileError, match="not a regular file of at most"):
        CertificateVerifier(KEY, nonce_file=path)
