"""Which candidate a real episode may be recorded for (no ROS).

The learner records an episode with the candidate the flipper controller reports on
``active_policy``. That topic is outside data: any process on the DDS domain can
publish a well-formed report with an omega of its choosing, and the learner would
then fit its policy to it. :class:`CandidateBinding` ties the report to the
learner's own requests. A candidate becomes *bound* (episodes may be recorded for it)
only when, in this order,

1. the learner issued it (:meth:`CandidateBinding.issue`, which also makes its id
   unpredictable: the learner's ``it{n}-c{k}`` plus a random suffix from
   :mod:`secrets`, outside the seeded random stream of the learning results);
2. a safe certificate that the learner verified names that id with exactly the issued
   omega (:meth:`CandidateBinding.on_certified`), while it is the candidate being
   requested;
3. ``active_policy`` reports that id with exactly that omega
   (:meth:`CandidateBinding.on_active`; a report that arrives just before the
   certificate — two topics, two senders — counts once the certificate is in).

Any other report on ``active_policy`` is refused with the reason (a candidate this
learner never issued, one superseded by a later request — a report replayed —, one
never certified, or another omega) and *unbinds* the current candidate: the
controller may really have switched (to a certificate that came late, say), so the
learner records nothing until the bound candidate is reported again or a new
request succeeds. A refused report never reaches the dataset. An unreadable report
is not a report of the controller's and changes nothing (the node drops it earlier).
"""

from __future__ import annotations

import secrets
from collections import deque
from collections.abc import Callable, Iterable

from creps_ros.learning.candidate import Candidate, exact_omega
from creps_ros.learning.inputs import ActivePolicy

#: superseded candidate ids remembered to name a replayed report as such
REMEMBERED_IDS = 1024


def random_suffix() -> str:
    """16 hex digits from the operating system's random source."""
    return secrets.token_hex(8)


class CandidateBinding:
    """The learner's issued, certified and bound candidates (see the module docstring).

    :attr:`changes` counts the changes of the bound candidate (unbinding included): an
    episode is one candidate's if it did not change from start to end. Not thread-safe by
    itself: the node calls it under one lock.
    """

    def __init__(self, suffix: Callable[[], str] = random_suffix) -> None:
        self._suffix = suffix
        self._issued: Candidate | None = None      # the candidate being requested
        self._certified = False                     # ... has a verified certificate
        self._bound: Candidate | None = None        # episodes may be recorded for it
        self._last_report: ActivePolicy | None = None  # latest well-formed active_policy
        self.changes = 0                            # how often _bound changed
        self._superseded: deque[str] = deque(maxlen=REMEMBERED_IDS)

    # ------------------------------------------------------------------ events

    def issue(self, drawn: Candidate) -> Candidate:
        """The drawn candidate as sent to the gate: with a random nonce in its id. The
        bound candidate stays bound (the controller runs it until it activates another)."""
        if self._issued is not None:
            self._superseded.append(self._issued.id)
        self._issued = drawn.issued(self._suffix())
        self._certified = False
        return self._issued

    def on_certified(self, candidate_id: str, omega: Iterable[float]) -> str | None:
        """A verified safe certificate for ``candidate_id``: None if it certifies the
        candidate being requested with exactly its omega, else why it is ignored."""
        reason = self._mismatch(candidate_id, exact_omega(omega), "certificate")
        if reason is None:
            self._certified = True
            report = self._last_report
            if report is not None and self._issued.matches(report.candidate_id, report.omega):
                self._set_bound(self._issued)
        return reason

    def on_active(self, candidate_id: str, omega: Iterable[float]) -> str | None:
        """A report on ``active_policy``: None if the candidate is now bound, else why it
        was refused (and nothing is bound any more)."""
        reported = self._last_report = ActivePolicy(candidate_id, exact_omega(omega))
        if self._bound is not None and self._bound.matches(candidate_id, reported.omega):
            return None                             # the bound one, reported again
        reason = self._mismatch(candidate_id, reported.omega, "report")
        self._set_bound(self._issued if reason is None else None)
        return reason

    # ------------------------------------------------------------------ queries

    @property
    def bound(self) -> Candidate | None:
        """The candidate episodes may be recorded for, if any."""
        return self._bound

    def is_issued(self, candidate_id: str) -> bool:
        """Whether ``candidate_id`` is the candidate being requested."""
        return self._issued is not None and self._issued.id == candidate_id

    def is_certified(self, candidate_id: str) -> bool:
        return (self._certified and self._issued is not None
                and self._issued.id == candidate_id)

    def is_bound(self, candidate_id: str) -> bool:
        return self._bound is not None and self._bound.id == candidate_id

    # ------------------------------------------------------------------ helpers

    def _set_bound(self, candidate: Candidate | None) -> None:
        if candidate != self._bound:
            self._bound = candidate
            self.changes += 1

    def _mismatch(self, candidate_id: str, omega: tuple[float, ...], what: str) -> str | None:
        """None if ``candidate_id`` is the issued candidate with exactly ``omega`` (and,
        for a report, certified), else the reason."""
        issued = self._issued
        if issued is not None and candidate_id == issued.id:
            if omega != issued.omega:
                return (f"{what} for candidate {candidate_id!r} has another omega than the "
                        f"one this learner issued")
            if what == "report" and not self._certified:
                return f"candidate {candidate_id!r} has no verified safe certificate"
            return None
        if candidate_id in self._superseded:
            return (f"{what} for candidate {candidate_id!r}, which a later request "
                    f"superseded (replayed?)")
        return f"{what} for candidate {candidate_id!r}, which this learner did not issue"


__all__ = ["CandidateBinding", "REMEMBERED_IDS", "random_suffix"]
