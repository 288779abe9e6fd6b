"""Signed messages between the learner and the safety gate: candidates and verdicts.

Anyone on the DDS domain can send goals to the gate's ``safety_gate/evaluate`` action
and answer as a gate (the pip Fast DDS has no security plugins), so candidates and
verdicts carry an
HMAC-SHA256 made with the key file the gate and the flipper controller already share
(:func:`creps_ros.safety.certificate.load_key`). The code here works on the messages'
fields (:class:`SignedCandidate`, :class:`VerdictFields`); the nodes convert them to and
from creps_ros_interfaces/PolicyCandidate and GateVerdict
(:mod:`creps_ros.nodes.safety_messages`):

* a candidate is ``(candidate_id, omega, iteration, mac)``; the MAC covers the id and
  the exact omega (``float.hex``), not the iteration. The gate evaluates and certifies
  only candidates whose MAC verifies: an unsigned one (empty ``mac``), one signed with
  another key or one whose id or omega changed after signing is refused with
  :class:`CandidateAuthError`; a non-finite omega or an id over
  :data:`~creps_ros.common.wire.MAX_ID_CHARS` characters with
  :class:`~creps_ros.common.wire.InputError`;
* a verdict's MAC covers the candidate id and the status, so the learner skips a
  candidate only on a verdict the gate really gave (a process that could fake
  ``unsafe`` verdicts could choose which samples reach the dataset); a safe verdict
  also needs the certificate, which the learner verifies like the controller does
  (:func:`check_verdict`); the action's result carries both.

Each MAC is computed over a canonical JSON object whose ``format`` names the message
kind, so a candidate's MAC is never valid for a verdict or a certificate, and the
reverse. A captured signed message can be sent again as it is: the gate answers a
candidate id it has judged with the verdict it gave, and evaluates and certifies
nothing new (:class:`creps_ros.safety.gate.SafetyGate`); the learner
binds episodes only to its current candidate (:mod:`creps_ros.learning.binding`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from creps_ros.common.wire import InputError, bounded_str, finite_vector
from creps_ros.core.flipper_policy import N_PARAMS
from creps_ros.safety.certificate import (
    Certificate,
    CertificateError,
    CertificateVerifier,
    SignedCertificate,
)
from creps_ros.safety.mac import MAC_HEX, as_list, mac_matches, mac_of

CANDIDATE_FORMAT = "creps_ros.candidate"
VERDICT_FORMAT = "creps_ros.verdict"
VERSION = 1
#: verdict statuses a gate gives
VERDICT_STATUSES = ("safe", "unsafe", "rejected")


class CandidateAuthError(InputError):
    """A well-formed candidate that is not signed with the shared key."""


def _candidate_payload(candidate_id: str, omega: Iterable[float]) -> dict:
    return {"format": CANDIDATE_FORMAT, "version": VERSION, "candidate_id": candidate_id,
            "omega": [float(v).hex() for v in omega]}


@dataclass(frozen=True)
class SignedCandidate:
    """A candidate as its fields (the PolicyCandidate message's). Built from a message it
    holds whatever the sender put there: :func:`parse_signed_candidate` checks it."""

    candidate_id: object
    omega: object
    mac: object
    #: the learner's iteration (not covered by the MAC: informative only)
    iteration: object = 0


def sign_candidate(key: bytes, candidate_id: str, omega: Iterable[float],
                   iteration: int = 0) -> SignedCandidate:
    """A candidate signed with ``key``."""
    values = [float(v) for v in omega]
    if len(values) != N_PARAMS or not all(np.isfinite(values)):
        raise ValueError(f"omega must be {N_PARAMS} finite values")
    cid = str(candidate_id)
    return SignedCandidate(cid, tuple(values), mac_of(key, _candidate_payload(cid, values)),
                           int(iteration))


def parse_signed_candidate(candidate: SignedCandidate, key: bytes) -> tuple[str, np.ndarray]:
    """``(candidate_id, omega)`` of a candidate signed with ``key``.

    Raises :class:`CandidateAuthError` for a readable candidate that is unsigned or
    whose MAC does not verify, :class:`~creps_ros.common.wire.InputError` for anything
    else it does not accept (an id over 128 characters, an omega that is not 6 finite
    numbers); never anything else.
    """
    if not isinstance(candidate, SignedCandidate):
        raise InputError(f"a candidate must be a SignedCandidate, got "
                         f"{type(candidate).__name__}")
    cid = bounded_str(candidate.candidate_id, "candidate_id")
    omega = finite_vector(as_list(candidate.omega), N_PARAMS, "omega")
    mac = candidate.mac
    if mac == "" or mac is None:
        raise CandidateAuthError(
            "unsigned candidate (empty mac): the gate evaluates only candidates signed by "
            "the learner with the shared key_file")
    if not isinstance(mac, str) or not MAC_HEX.fullmatch(mac):
        raise CandidateAuthError("candidate mac must be 64 lowercase hex digits")
    if not mac_matches(key, _candidate_payload(cid, omega), mac):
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
    return mac_of(key, _verdict_payload(str(candidate_id), status))


@dataclass(frozen=True)
class CheckedVerdict:
    """A verdict whose MAC verified; ``certificate`` (verified) for a safe one."""

    candidate_id: str
    status: str
    certificate: Certificate | None


@dataclass(frozen=True)
class VerdictFields:
    """The signed fields of a GateVerdict message, as received (unchecked)."""

    candidate_id: object
    status: object
    mac: object


def verify_verdict(key: bytes, fields: VerdictFields) -> CheckedVerdict:
    """A verdict whose MAC verifies (its certificate, if safe, not yet attached: see
    :func:`attach_certificate`), or InputError if it is not one the gate signed."""
    cid = bounded_str(fields.candidate_id, "verdict candidate id")
    status, mac = fields.status, fields.mac
    if status not in VERDICT_STATUSES:
        raise InputError("verdict status is not one of " + ", ".join(VERDICT_STATUSES))
    if not isinstance(mac, str) or not MAC_HEX.fullmatch(mac):
        raise InputError("verdict has no mac of 64 lowercase hex digits (unsigned)")
    if not mac_matches(key, _verdict_payload(cid, str(status)), mac):
        raise InputError("verdict signature does not match (forged or tampered)")
    return CheckedVerdict(cid, str(status), None)


def attach_certificate(checked: CheckedVerdict, cert: Certificate) -> CheckedVerdict:
    """A verified safe verdict with its (verified) certificate, or InputError if the
    certificate names another candidate."""
    if checked.status != "safe":
        raise InputError(f"a certificate for a {checked.status} verdict")
    if cert.candidate_id != checked.candidate_id:
        raise InputError("safe verdict whose certificate names another candidate")
    return CheckedVerdict(checked.candidate_id, "safe", cert)


def check_verdict(key: bytes, fields: VerdictFields, certificate: SignedCertificate | None,
                  verifier: CertificateVerifier, now: float) -> CheckedVerdict:
    """A gate verdict read from its fields, or InputError if it is not one the gate
    signed; a safe verdict also needs a ``certificate`` that ``verifier`` accepts at
    ``now`` for the same candidate id."""
    checked = verify_verdict(key, fields)
    if checked.status != "safe":
        return checked
    if certificate is None:
        raise InputError("safe verdict without a certificate")
    try:
        cert = verifier.verify(certificate, now)
    except CertificateError as exc:
        raise InputError(f"safe verdict without a valid certificate ({exc})") from exc
    return attach_certificate(checked, cert)


__all__ = ["CANDIDATE_FORMAT", "CandidateAuthError", "CheckedVerdict",
           "SignedCandidate", "VERDICT_FORMAT", "VERDICT_STATUSES", "VerdictFields",
           "attach_certificate", "check_verdict", "parse_signed_candidate", "sign_candidate",
           "sign_verdict", "verify_verdict"]
