"""Requesting a policy for the robot, without ROS: sample, have the gate judge, resample
while unsafe, wait for the controller to activate the certified one.

:class:`VerdictDesk` is where the gate's and the controller's answers about the candidate
being requested meet, from any thread: verdicts whose MAC verified, certificates that
verified (a safe verdict counts once its certificate has come, in either order:
:class:`~creps_ros.safety.signing.CertificatePairing`), and the controller's reports of
its active policy, all checked against the learner's own candidates
(:class:`~creps_ros.learning.binding.CandidateBinding`). :func:`request_policy` is the
request's loop over it; the node sends each signed candidate and converts the answers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from creps_ros.learning.binding import CandidateBinding
from creps_ros.learning.candidate import Candidate
from creps_ros.learning.learner_state import Learner
from creps_ros.safety.certificate import Certificate
from creps_ros.safety.signing import CertificatePairing, CheckedVerdict

__all__ = ["RequestOutcome", "Verdict", "VerdictDesk", "request_policy"]


@dataclass(frozen=True)
class Verdict:
    """A complete verdict on the requested candidate (a safe one with its certificate)."""

    checked: CheckedVerdict
    #: the verdict as the gate reported it (the node's message, for its figures)
    report: Any
    #: the gate's reason, as reported
    reason: str


class VerdictDesk:
    """The candidate being requested and the answers about it (thread-safe)."""

    def __init__(self, binding: CandidateBinding | None = None) -> None:
        self.binding = binding or CandidateBinding()
        self._pairing = CertificatePairing()
        self._verdicts: dict[str, Verdict] = {}   # complete, for the candidate requested
        self._reports: dict[str, tuple[Any, str]] = {}   # its verdict as received
        self._cv = threading.Condition()

    def is_issued(self, candidate_id: str) -> bool:
        """Whether ``candidate_id`` is the learner's own, issued by this request."""
        with self._cv:
            return self.binding.is_issued(candidate_id)

    def issue(self, drawn: Candidate) -> Candidate:
        """The drawn candidate as sent to the gate (with its nonce); the answers about
        earlier ones are forgotten."""
        with self._cv:
            issued = self.binding.issue(drawn)
            self._verdicts.clear()
            self._reports.clear()
            self._pairing.clear()
        return issued

    def on_verdict(self, checked: CheckedVerdict, report: Any, reason: str) -> str | None:
        """A verdict whose MAC verified; why it was ignored, else None."""
        with self._cv:
            if not self.binding.is_issued(checked.candidate_id):
                return None   # a new request began meanwhile
            self._reports.setdefault(checked.candidate_id, (report, reason))
            return self._on_paired(self._pairing.on_verdict(checked))

    def on_certificate(self, cert: Certificate) -> str | None:
        """A certificate that verified; why it was ignored, else None."""
        with self._cv:
            if not self.binding.is_issued(cert.candidate_id):
                return None
            return self._on_paired(self._pairing.on_certificate(cert))

    def on_active(self, candidate_id: str, omega: Iterable[float]) -> str | None:
        """The controller's report of its active policy; why it was refused, else None."""
        with self._cv:
            reason = self.binding.on_active(candidate_id, omega)
            self._cv.notify_all()
        return reason

    def bound(self) -> tuple[Candidate | None, int]:
        """The bound candidate (certified and reported active) and the binding's change
        count."""
        with self._cv:
            return self.binding.bound, self.binding.changes

    def pending(self) -> dict[str, Verdict]:
        """The complete verdicts not yet taken (a copy)."""
        with self._cv:
            return dict(self._verdicts)

    def wait_verdict(self, candidate_id: str, timeout: float) -> Verdict | None:
        """The complete verdict on ``candidate_id`` within ``timeout`` wall seconds."""
        with self._cv:
            if not self._cv.wait_for(lambda: candidate_id in self._verdicts, timeout):
                return None
            return self._verdicts.pop(candidate_id)

    def wait_bound(self, candidate_id: str, timeout: float) -> bool:
        """Whether the controller reports ``candidate_id`` active within ``timeout``."""
        with self._cv:
            return self._cv.wait_for(lambda: self.binding.is_bound(candidate_id), timeout)

    def _on_paired(self, checked: CheckedVerdict | None) -> str | None:
        """A verdict complete (a safe one with its certificate); holds the lock."""
        if checked is None:
            return None   # a safe verdict waiting for its certificate, or the reverse
        if checked.certificate is not None:
            reason = self.binding.on_certified(checked.candidate_id,
                                               checked.certificate.omega)
            if reason is not None:
                return f"certificate ignored: {reason}"
        report, reason = self._reports[checked.candidate_id]
        self._verdicts.setdefault(checked.candidate_id, Verdict(checked, report, reason))
        self._cv.notify_all()
        return None


@dataclass(frozen=True)
class RequestOutcome:
    """How a request ended; ``verdict`` is the gate's last one judged."""

    success: bool
    message: str
    attempts: int = 0
    candidate_id: str = ""
    omega: tuple[float, ...] = ()
    verdict: Verdict | None = None


def request_policy(learner: Learner, desk: VerdictDesk,
                   send: Callable[[Candidate], None], max_tries: int,
                   verdict_timeout: float, activation_timeout: float,
                   progress: Callable[[int, str], None] = lambda attempt, cid: None,
                   log: Callable[[str], None] = lambda text: None) -> RequestOutcome:
    """Sample from ``learner``, ``send`` each issued candidate to the gate, resample while
    the verdict is unsafe (at most ``max_tries``), then wait for the controller to activate
    the certified one. A ``rejected`` verdict ends the request (it
    is not a judgement of omega: resampling would skip it)."""
    verdict: Verdict | None = None
    for attempt in range(1, max_tries + 1):
        candidate = desk.issue(learner.propose())
        cid, omega = candidate.id, candidate.omega
        send(candidate)
        progress(attempt, cid)
        judged = desk.wait_verdict(cid, verdict_timeout)
        if judged is None:
            return RequestOutcome(False, f"no verdict for {cid} within {verdict_timeout} s",
                                  attempt, verdict=verdict)
        verdict = judged
        status = verdict.checked.status
        if status == "rejected":
            return RequestOutcome(False, f"the gate rejected {cid}: {verdict.reason}",
                                  attempt, verdict=verdict)
        if status != "safe":
            log(f"attempt {attempt}: {cid} {verdict.reason}")
            continue
        if desk.wait_bound(cid, activation_timeout):
            return RequestOutcome(True, f"activated {cid} after {attempt} candidate(s): "
                                        f"omega {np.round(omega, 4).tolist()}", attempt, cid,
                                  omega, verdict)
        return RequestOutcome(False, f"{cid} certified but the controller did not activate "
                                     f"it", attempt, verdict=verdict)
    return RequestOutcome(False, f"no safe candidate in {max_tries} tries", max_tries,
                          verdict=verdict)
