"""Signed messages between the learner and the safety gate: candidates and verdicts.

Anyone on the DDS domain can publish on ``safety_gate/candidates`` and
``safety_gate/verdicts`` (the pip Fast DDS has no security plugins), so both carry an
HMAC-SHA256 made with the key file the gate and the flipper controller already share
(:func:`creps_ros.safety.certificate.load_key`):

* a candidate is ``{"candidate_id": str, "omega": [6 numbers], "mac": "<64 hex>"}``; the
  MAC covers the id and the exact omega (``float.hex``). The gate evaluates and certifies
  only candidates whose MAC verifies: an unsigned one (the format of earlier versions,
  without ``mac``), one signed with another key or one whose id or omega changed after
  signing is refused with :class:`CandidateAuthError`;
* a verdict's MAC covers the candidate id and the status, so the learner skips a
  candidate only on a verdict the gate really gave (a process that could fake
  ``unsafe`` verdicts could choose which samples reach the dataset); a safe verdict
  also carries the certificate, which the learner verifies like the controller does
  (:func:`check_verdict`).

Each MAC is computed over a canonical JSON object whose ``format`` names the message
kind, so a candidate's MAC is never valid for a verdict or a certificate, and the
reverse. A captured signed message can be sent again as it is: the gate refuses a
candidate id it has seen before (:class:`creps_ros.safety.gate.SafetyGate`), the learner
binds episodes only to its current candidate (:mod:`creps_ros.learning.binding`).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from creps_ros.common.wire import (
    InputError,
    bounded_str,
    finite_vector,
    parse_json,
    require_object,
)
from creps_ros.core.flipper_policy import N_PARAMS
from creps_ros.safety.certificate import (
    MAX_CERTIFICATE_BYTES,
    Certificate,
    CertificateError,
    CertificateVerifier,
)

CANDIDATE_FORMAT = "creps_ros.candidate"
VERDICT_FORMAT = "creps_ros.verdict"
VERSION = 1
#: longest candidate accepted [bytes]; a signed one is ~250 B
MAX_CANDIDATE_BYTES = 4096
#: verdict statuses a gate gives
VERDICT_STATUSES = ("safe", "unsafe", "rejected")
_MAC_HEX = re.compile(r"[0-9a-f]{64}")


class CandidateAuthError(InputError):
    """A well-formed candidate that is not signed with the shared key."""


def _mac(key: bytes, payload: dict) -> str:
    canonical = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    return hmac.new(key, canonical, hashlib.sha256).hexdigest()


def _candidate_payload(candidate_id: str, omega: Iterable[float]) -> dict:
    return {"format": CANDIDATE_FORMAT, "version": VERSION, "candidate_id": candidate_id,
            "omega": [float(v).hex() for v in omega]}


def sign_candidate(key: bytes, candidate_id: str, omega: Iterable[float]) -> str:
    """The wire string of a candidate signed with ``key``."""
    values = [float(v) for v in omega]
    if len(values) != N_PARAMS or not all(np.isfinite(values)):
        raise ValueError(f"omega must be {N_PARAMS} finite values")
    return json.dumps({"candidate_id": str(candidate_id), "omega": values,
                       "mac": _mac(key, _candidate_payload(str(candidate_id), values))})


def parse_signed_candidate(text: object, key: bytes) -> tuple[str, np.ndarray]:
    """``(candidate_id, omega)`` of a candidate signed with ``key``.

    Raises :class:`CandidateAuthError` for a readable candidate that is unsigned or
    whose MAC does not verify, :class:`~creps_ros.common.wire.InputError` for anything
    else it does not accept; never anything else.
    """
    doc = require_object(parse_json(text, max_bytes=MAX_CANDIDATE_BYTES, what="candidate"),
                         ("candidate_id", "omega"), "candidate")
    cid = bounded_str(doc["candidate_id"], "candidate_id")
    omega = finite_vector(doc["omega"], N_PARAMS, "omega")
    if "mac" not in doc:
        raise CandidateAuthError(
            "unsigned candidate (no 'mac'): the gate evaluates only candidates signed by "
            "the learner with the shared key_file; the unsigned format of earlier versions "
            "is no longer accepted")
    mac = doc["mac"]
    if not isinstance(mac, str) or not _MAC_HEX.fullmatch(mac):
        raise CandidateAuthError("candidate mac must be 64 lowercase hex digits")
    if not hmac.compare_digest(_mac(key, _candidate_payload(cid, omega)), mac):
        raise CandidateAuthError("candidate signature does not match (another key, or "
                                 "candidate_id/omega changed after signing)")
    return cid, np.array(omega, dtype=float)


def _verdict_payload(candidate_id: str, status: str) -> dict:
    return {"format": VERDICT_FORMAT, "version": VERSION, "candidate_id": candidate_id,
            "status": status}


def sign_verdict(key: bytes, candidate_id: str, status: str) -> str:
    """The MAC the gate attaches to its verdict on ``candidate_id``."""
    if status not in VERDICT_STATUSES:
        raise ValueError(f"unknown verdict status {status!r}")
    return _mac(key, _verdict_payload(str(candidate_id), status))


@dataclass(frozen=True)
class CheckedVerdict:
    """A verdict whose MAC verified; ``certificate`` (verified) for a safe one."""

    candidate_id: str
    status: str
    certificate: Certificate | None


#: longest verdict field read [bytes] (the certificate, JSON-encoded once more)
MAX_VERDICT_FIELD_BYTES = 2 * MAX_CERTIFICATE_BYTES


def check_verdict(key: bytes, candidate_id: object, fields: Mapping[str, str],
                  verifier: CertificateVerifier, now: float) -> CheckedVerdict:
    """A gate verdict read from its fields (``status``, ``mac`` and, if safe,
    ``certificate``, each JSON-encoded as the gate node publishes them), or InputError
    if it is not one the gate signed; a safe verdict also needs a certificate that
    ``verifier`` accepts at ``now`` for the same candidate id."""
    cid = bounded_str(candidate_id, "verdict candidate id")

    def field(name: str) -> object:
        return parse_json(fields.get(name), max_bytes=MAX_VERDICT_FIELD_BYTES,
                          what=f"verdict {name}")

    status, mac = field("status"), field("mac")
    if status not in VERDICT_STATUSES:
        raise InputError("verdict status is not one of " + ", ".join(VERDICT_STATUSES))
    if not isinstance(mac, str) or not _MAC_HEX.fullmatch(mac):
        raise InputError("verdict has no mac of 64 lowercase hex digits (unsigned)")
    if not hmac.compare_digest(_mac(key, _verdict_payload(cid, str(status))), mac):
        raise InputError("verdict signature does not match (forged or tampered)")
    if status != "safe":
        return CheckedVerdict(cid, str(status), None)
    try:
        cert = verifier.verify(field("certificate"), now)
    except CertificateError as exc:
        raise InputError(f"safe verdict without a valid certificate ({exc})") from exc
    if cert.candidate_id != cid:
        raise InputError("safe verdict whose certificate names another candidate")
    return CheckedVerdict(cid, "safe", cert)


__all__ = ["CANDIDATE_FORMAT", "CandidateAuthError", "CheckedVerdict", "MAX_CANDIDATE_BYTES",
           "VERDICT_FORMAT", "VERDICT_STATUSES", "check_verdict", "parse_signed_candidate",
           "sign_candidate", "sign_verdict"]
