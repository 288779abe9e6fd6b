"""The safety gate's logic without ROS: a bounded queue, a worker, verdicts, certificates.

Every candidate gets exactly one verdict: ``safe`` (with a signed certificate),
``unsafe`` (which variant failed, with which event), or ``rejected`` (malformed
input, or the queue was full — a burst never grows memory without limit). The
evaluation runs on a worker thread (its rollouts in a process pool), so the node's
executor stays responsive while a verdict is being computed.

A candidate is outside data (the fields of a PolicyCandidate message as received,
:class:`~creps_ros.safety.signing.SignedCandidate`): :func:`parse_candidate` refuses an
id over 128 characters before any other work and raises
:class:`~creps_ros.common.wire.InputError` for anything else it does not accept, so
:meth:`SafetyGate.submit` answers every message with a verdict and never raises.

Only the learner may have a policy certified: a candidate must carry the learner's MAC
made with the gate's own key (:mod:`creps_ros.safety.signing`); an unsigned or wrongly
signed one is ``rejected`` ("unauthenticated candidate: ..."), and so is a candidate id
the gate has queued before (a captured candidate sent again), among the last
:data:`REMEMBERED_IDS`.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from creps_ros.common.wire import InputError, bounded_str
from creps_ros.safety.certificate import SignedCertificate, issue_certificate
from creps_ros.safety.signing import (
    CandidateAuthError,
    SignedCandidate,
    parse_signed_candidate,
    sign_verdict,
)

#: candidate id of a verdict for a candidate whose id cannot be read
UNKNOWN_ID = "unknown"
#: candidate ids remembered to refuse a candidate sent twice (the learner's are random)
REMEMBERED_IDS = 4096


@dataclass(frozen=True)
class Evaluation:
    """What the cautious simulator says about one policy."""

    safe: bool
    reward: float
    constraints: tuple[float, ...]
    failing_variant: str | None = None
    event: str | None = None
    margins: dict[str, float] = field(default_factory=dict)


class VerdictStatus(StrEnum):
    """The gate's answer (a ``str``: equal to its value, serialised as it)."""

    #: safe in every variant: the verdict carries a certificate
    SAFE = "safe"
    #: unsafe in at least one variant
    UNSAFE = "unsafe"
    #: not evaluated (malformed, unauthenticated, replayed, queue full, evaluation failed)
    REJECTED = "rejected"


@dataclass(frozen=True)
class GateVerdict:
    candidate_id: str
    status: VerdictStatus
    reason: str
    omega: tuple[float, ...] | None
    evaluation: Evaluation | None
    seconds: float
    certificate: SignedCertificate | None = None
    #: the gate's MAC over (candidate id, status), so the learner can tell the gate's
    #: verdicts from forged ones (:func:`signed_verdict`)
    mac: str = ""


def signed_verdict(verdict: GateVerdict, key: bytes) -> GateVerdict:
    """``verdict`` with its MAC under ``key``
    (:func:`~creps_ros.safety.signing.sign_verdict`)."""
    return dataclasses.replace(verdict, mac=sign_verdict(key, verdict.candidate_id,
                                                         str(verdict.status)))


def parse_candidate(candidate: SignedCandidate, key: bytes) -> tuple[str, np.ndarray]:
    """A candidate (id of at most 128 characters, 6 finite omega values, mac) signed with
    ``key`` -> (id, omega); :class:`~creps_ros.safety.signing.CandidateAuthError` for an
    unsigned or wrongly signed one, :class:`~creps_ros.common.wire.InputError` for any
    other input."""
    return parse_signed_candidate(candidate, key)


class SafetyGate:
    """Bounded queue + one worker thread; results go to ``on_verdict`` (any thread)."""

    def __init__(self, evaluate: Callable[[np.ndarray], Evaluation], key: bytes, *,
                 model_id: str, clock: Callable[[], float], validity_s: float = 60.0,
                 max_queue: int = 8, on_verdict: Callable[[GateVerdict], None]) -> None:
        self.evaluate = evaluate
        self._key = key
        self.model_id = model_id
        self.clock = clock
        self.validity_s = validity_s
        self.on_verdict = on_verdict
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._seen_ids: OrderedDict[str, None] = OrderedDict()  # submit() only
        self._stop = threading.Event()
        self.processed = 0
        self.busy_with: str | None = None
        self._worker = threading.Thread(target=self._run, name="safety_gate", daemon=True)
        self._worker.start()

    def submit(self, candidate: SignedCandidate) -> None:
        """Queue a candidate (its fields as received); malformed or overflowing ones get
        a verdict at once."""
        t0 = time.perf_counter()
        try:
            cid, omega = parse_candidate(candidate, self._key)
        except CandidateAuthError as exc:
            self._answer(GateVerdict(_best_effort_id(candidate), VerdictStatus.REJECTED,
                                        f"unauthenticated candidate: {exc}", None, None,
                                        time.perf_counter() - t0))
            return
        except InputError as exc:
            cid = _best_effort_id(candidate)
            self._answer(GateVerdict(cid, VerdictStatus.REJECTED,
                                        f"malformed candidate: {exc}", None, None,
                                        time.perf_counter() - t0))
            return
        if cid in self._seen_ids:
            self._answer(GateVerdict(
                cid, VerdictStatus.REJECTED, "replayed candidate: this id was submitted before",
                tuple(omega), None, time.perf_counter() - t0))
            return
        try:
            self._queue.put_nowait((cid, omega))
        except queue.Full:
            self._answer(GateVerdict(
                cid, VerdictStatus.REJECTED,
                f"queue full ({self._queue.maxsize} waiting); resubmit later",
                tuple(omega), None, time.perf_counter() - t0))
            return
        self._seen_ids[cid] = None
        while len(self._seen_ids) > REMEMBERED_IDS:
            self._seen_ids.popitem(last=False)

    def _answer(self, verdict: GateVerdict) -> None:
        """Every verdict leaves the gate signed."""
        self.on_verdict(signed_verdict(verdict, self._key))

    @property
    def queue_length(self) -> int:
        return self._queue.qsize()

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._worker.join(timeout)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                cid, omega = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.busy_with = cid
            t0 = time.perf_counter()
            try:
                ev = self.evaluate(omega)
            except Exception as exc:  # the gate must answer, and never certify on error
                verdict = GateVerdict(cid, VerdictStatus.REJECTED, f"evaluation failed: {exc!r}",
                                      tuple(omega), None, time.perf_counter() - t0)
            else:
                seconds = time.perf_counter() - t0
                if ev.safe:
                    cert = issue_certificate(self._key, omega, candidate_id=cid,
                                             now=self.clock(), validity_s=self.validity_s,
                                             model_id=self.model_id)
                    verdict = GateVerdict(cid, VerdictStatus.SAFE, "safe in every variant",
                                          tuple(omega), ev, seconds, cert)
                else:
                    verdict = GateVerdict(
                        cid, VerdictStatus.UNSAFE,
                        f"unsafe: {ev.event} in variant {ev.failing_variant}",
                        tuple(omega), ev, seconds)
            self.processed += 1
            self.busy_with = None
            self._answer(verdict)


def _best_effort_id(candidate: object) -> str:
    """The candidate id of a rejected candidate if it can be read, else :data:`UNKNOWN_ID`."""
    try:
        return bounded_str(getattr(candidate, "candidate_id", None), "candidate_id")
    except InputError:
        return UNKNOWN_ID
