"""Requesting a policy for the robot, without ROS: sample, have the gate judge, resample
while unsafe, wait for the controller to activate the certified one.

The gate's judgement is one call, ``judge(candidate)``: the node sends the signed
candidate as a goal of the gate's ``evaluate`` action and returns the verdict (a safe
one with its certificate, both verified) or why there is none. :class:`VerdictDesk` is
where the verdict on the candidate being requested meets the controller's reports of its
active policy (from another thread), both checked against the learner's own candidates
(:class:`~creps_ros.learning.binding.CandidateBinding`). :func:`request_policy` is the
request's loop.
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
from creps_ros.safety.signing import CheckedVerdict

__all__ = ["Judge", "RequestOutcome", "Verdict", "VerdictDesk", "request_policy"]


@dataclass(frozen=True)
class Verdict:
    """The gate's verified verdict on a candidate (a safe one with its certificate)."""

    checked: CheckedVerdict
    #: the verdict as the gate reported it (the node's message, for its figures)
    report: Any
    #: the gate's reason, as reported
    reason: str


#: ``judge(candidate)``: the gate's verified verdict on the issued candidate, or why
#: there is none (no gate, no answer in time, the answer did not verify)
Judge = Callable[[Candidate], "Verdict | str"]


class VerdictDesk:
    """The candidate being requested, its certificate and the controller's reports
    (thread-safe)."""

    def __init__(self, binding: CandidateBinding | None = None) -> None:
        self.binding = binding or CandidateBinding()
        self._cv = threading.Condition()

    def issue(self, drawn: Candidate) -> Candidate:
        """The drawn candidate as sent to the gate (with its nonce)."""
        with self._cv:
            return self.binding.issue(drawn)

    def on_verdict(self, verdict: Verdict) -> str | None:
        """The gate's verified verdict on the issued candidate; why it cannot be used (a
        certificate for another omega or candidate), else None."""
        checked = verdict.checked
        with self._cv:
            if not self.binding.is_issued(checked.candidate_id):
                return f"verdict for {checked.candidate_id!r}, which is not being requested"
            if checked.certificate is None:
                return None
            cert = checked.certificate      # (check_verdict pairs them; so does this)
            reason = self.binding.on_certified(cert.candidate_id, cert.omega)
            self._cv.notify_all()
        return None if reason is None else f"certificate refused: {reason}"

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

    def wait_bound(self, candidate_id: str, timeout: float) -> bool:
        """Whether the controller reports ``candidate_id`` active within ``timeout``."""
        with self._cv:
            return self._cv.wait_for(lambda: self.binding.is_bound(candidate_id), timeout)


@dataclass(frozen=True)
class RequestOutcome:
    """How a request ended; ``verdict`` is the gate's last one judged."""

    success: bool
    message: str
    attempts: int = 0
    candidate_id: str = ""
    omega: tuple[float, ...] = ()
    verdict: Verdict | None = None


def request_policy(learner: Learner, desk: VerdictDesk, judge: Judge, max_tries: int,
                   activation_timeout: float,
                   progress: Callable[[int, str], None] = lambda attempt, cid: None,
                   log: Callable[[str], None] = lambda text: None) -> RequestOutcome:
    """Sample from ``learner``, have the gate ``judge`` each issued candidate, resample
    while the verdict is unsafe (at most ``max_tries``), then wait for the controller to
    activate the certified one. A ``rejected`` verdict ends the request (it is not a
    judgement of omega: resampling would skip it)."""
    verdict: Verdict | None = None
    for attempt in range(1, max_tries + 1):
        candidate = desk.issue(learner.propose())
        cid, omega = candidate.id, candidate.omega
        progress(attempt, cid)
        judged = judge(candidate)
        if isinstance(judged, str):
            return RequestOutcome(False, judged, attempt, verdict=verdict)
        verdict = judged
        problem = desk.on_verdict(verdict)
        if problem is not None:
            return RequestOutcome(False, problem, attempt, verdict=verdict)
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
