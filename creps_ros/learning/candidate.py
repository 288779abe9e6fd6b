"""A candidate of the real phase: one policy drawn for the robot (no ROS).

One type from the draw to the episode record: :meth:`Learner.propose
<creps_ros.learning.learner_state.Learner.propose>` draws it (``iteration``, ``index``,
``omega``), the learner's request gives it a ``nonce`` before it leaves for the gate
(:class:`~creps_ros.learning.binding.CandidateBinding`: an id nobody can guess), and its
string form :attr:`Candidate.id` — ``it{iteration}-c{index}-{nonce}`` — is the wire id
the gate certifies, the controller reports and the dataset keeps. What comes back from
other nodes is a claim about an id (:class:`~creps_ros.learning.inputs.ActivePolicy`),
compared with the candidate, never turned into one.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = ["Candidate", "exact_omega", "parse_candidate_id"]

_ID = re.compile(r"it(0|[1-9][0-9]{0,9})-c(0|[1-9][0-9]{0,17})(?:-([0-9A-Za-z]{1,64}))?")


def exact_omega(omega: Iterable[float]) -> tuple[float, ...]:
    """Omega as a tuple of Python floats, bit for bit (what certificates sign)."""
    return tuple(float(v) for v in omega)


@dataclass(frozen=True)
class Candidate:
    """A policy drawn in the real phase: where it was drawn, its exact omega and the
    nonce that makes its wire id unpredictable (empty until the request issues it)."""

    iteration: int
    index: int
    omega: tuple[float, ...]
    nonce: str = ""

    @property
    def id(self) -> str:
        """The wire id: ``it{iteration}-c{index}``, then ``-{nonce}`` once issued."""
        base = f"it{self.iteration}-c{self.index}"
        return f"{base}-{self.nonce}" if self.nonce else base

    def issued(self, nonce: str) -> Candidate:
        """This candidate with its nonce (the one sent to the gate)."""
        return dataclasses.replace(self, nonce=nonce)

    def matches(self, candidate_id: str, omega: Iterable[float]) -> bool:
        """Whether a report names this candidate with exactly its omega."""
        return candidate_id == self.id and exact_omega(omega) == self.omega


def parse_candidate_id(candidate_id: str) -> tuple[int, int, str] | None:
    """(iteration, index, nonce) of a wire id of this learner's form, else None (an id
    from a dataset or a bag; candidates themselves carry their fields)."""
    m = _ID.fullmatch(candidate_id)
    return None if m is None else (int(m.group(1)), int(m.group(2)), m.group(3) or "")
