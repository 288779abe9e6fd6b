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
signed one is ``rejected`` ("unauthenticated candidate: ..."). A candidate id the gate
has judged, among the last :data:`REMEMBERED_IDS`, is not evaluated again: the same
signed candidate sent again gets the verdict it got (a client that lost its answer
retries; a captured candidate sent again by someone else earns nothing new — no new
certificate, nothing published). Once the certificate of a safe one has expired, it gets
``rejected`` instead ("... certificate expired ...; send a new candidate"): a verdict
whose certificate no controller accepts is no answer, and a candidate is certified once.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import OrderedDict, deque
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
#: judged candidate ids whose verdict a second submission gets again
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


#: ``reply(verdict)``: the one verdict for a submission
Reply = Callable[[GateVerdict], None]
#: ``progress(queue_position, done, total)``: a submission waiting (its place in the
#: queue, 0 once it is evaluated) and the variant rollouts finished of ``total``
Progress = Callable[[int, int, int], None]


@dataclass(eq=False)
class _Job:
    """One candidate queued or being evaluated, and the submissions waiting for it."""

    candidate_id: str
    omega: np.ndarray
    waiters: list[tuple[Reply | None, Progress | None]]
    started: bool = False


class SafetyGate:
    """Bounded queue + one worker thread.

    :meth:`submit` answers each submission exactly once through its ``reply`` (from any
    thread). ``on_verdict`` hears every verdict the gate *makes* (a candidate evaluated,
    or rejected), once: the node publishes those (log topic, certificates). A candidate
    id the gate has judged (among the last :data:`REMEMBERED_IDS`) or is judging is not
    evaluated again: a second submission of it gets the same verdict — so a client that
    lost an answer may send the same signed candidate again — and only the first one is
    ``on_verdict``'s.
    """

    def __init__(self, evaluate: Callable[..., Evaluation], key: bytes, *,
                 model_id: str, clock: Callable[[], float], validity_s: float = 60.0,
                 max_queue: int = 8, on_verdict: Callable[[GateVerdict], None],
                 rollouts: int = 0) -> None:
        """``evaluate(omega, progress=...)`` judges one policy (``progress(done, total)``
        over its variant rollouts, of ``rollouts``)."""
        self.evaluate = evaluate
        self._key = key
        self.model_id = model_id
        self.clock = clock
        self.validity_s = validity_s
        self.on_verdict = on_verdict
        self.rollouts = int(rollouts)
        self.max_queue = int(max_queue)
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._queue: deque[_Job] = deque()                  # waiting, oldest first
        self._jobs: dict[str, _Job] = {}                    # queued or being evaluated
        self._judged: OrderedDict[str, GateVerdict] = OrderedDict()  # newest last
        self._stop = threading.Event()
        self.processed = 0
        self.busy_with: str | None = None
        self._worker = threading.Thread(target=self._run, name="safety_gate", daemon=True)
        self._worker.start()

    def authenticate(self, candidate: SignedCandidate) -> GateVerdict | None:
        """None if ``candidate`` is well formed and signed with the gate's key, else the
        ``rejected`` verdict it would get (not yet given to anyone)."""
        try:
            parse_candidate(candidate, self._key)
        except CandidateAuthError as exc:
            return GateVerdict(_best_effort_id(candidate), VerdictStatus.REJECTED,
                               f"unauthenticated candidate: {exc}", None, None, 0.0)
        except InputError as exc:
            return GateVerdict(_best_effort_id(candidate), VerdictStatus.REJECTED,
                               f"malformed candidate: {exc}", None, None, 0.0)
        return None

    def submit(self, candidate: SignedCandidate, reply: Reply | None = None,
               progress: Progress | None = None) -> _Job | None:
        """Judge a candidate (its fields as received); ``reply`` gets its one verdict: at
        once if it is malformed, unauthenticated, judged before or the queue is full,
        else when the worker has evaluated it. Returns the job a later :meth:`withdraw`
        names (None if the answer was given at once)."""
        t0 = time.perf_counter()
        refusal = self.authenticate(candidate)
        if refusal is not None:
            self._made(dataclasses.replace(refusal, seconds=time.perf_counter() - t0), reply)
            return None
        cid, omega = parse_candidate(candidate, self._key)
        with self._lock:
            judged = self._judged.get(cid)
            job = self._jobs.get(cid)
            if judged is None and job is None:
                if len(self._queue) >= self.max_queue:
                    full = True
                else:
                    full = False
                    job = self._jobs[cid] = _Job(cid, omega, [(reply, progress)])
                    self._queue.append(job)
                    position = len(self._queue)
                    self._ready.notify()
            elif job is not None and tuple(job.omega) == tuple(omega):
                job.waiters.append((reply, progress))
                position = self._position(job)
            else:
                job = None
        if judged is not None:
            if reply is not None:
                reply(self._again(judged, cid, omega, t0))
            return None
        if job is None:
            if full:
                self._made(GateVerdict(
                    cid, VerdictStatus.REJECTED,
                    f"queue full ({self.max_queue} waiting); resubmit later",
                    tuple(omega), None, time.perf_counter() - t0), reply)
            else:   # being judged with another omega: only the key holder can sign that
                self._made(GateVerdict(
                    cid, VerdictStatus.REJECTED,
                    "replayed candidate: this id is being judged with another omega",
                    tuple(omega), None, time.perf_counter() - t0), reply)
            return None
        if progress is not None:
            progress(position, 0, self.rollouts)
        return job

    def _again(self, judged: GateVerdict, cid: str, omega: np.ndarray,
               t0: float) -> GateVerdict:
        """The answer to a judged candidate sent again: the verdict it got, already
        signed — unless it was judged with another omega, or its certificate has expired
        (a certificate is never issued twice for one candidate: a replay must not earn a
        fresh one, so the learner sends a new candidate)."""
        def rejected(reason: str) -> GateVerdict:
            return signed_verdict(GateVerdict(cid, VerdictStatus.REJECTED, reason,
                                              tuple(omega), None,
                                              time.perf_counter() - t0), self._key)

        if judged.omega is not None and tuple(judged.omega) != tuple(omega):
            return rejected("replayed candidate: this id was judged with another omega")
        cert = judged.certificate
        if cert is not None and (late := self.clock() - float(cert.expires_at)) > 0:
            return rejected(f"judged safe, but its certificate expired {late:.1f} s ago; "
                            f"send a new candidate")
        return judged

    def withdraw(self, job: _Job, reply: Reply | None) -> bool:
        """Take back a submission whose candidate is still queued (not being evaluated):
        ``reply`` gets nothing from the gate any more. False if it is being evaluated or
        done (its verdict comes)."""
        with self._lock:
            if job.started:
                return False
            kept = [w for w in job.waiters if w[0] != reply]
            if len(kept) == len(job.waiters):
                return False
            job.waiters[:] = kept
            if not kept:   # nobody waits: not evaluated at all
                self._queue.remove(job)
                del self._jobs[job.candidate_id]
            return True

    def _position(self, job: _Job) -> int:
        """1-based place of a queued job, 0 once it is being evaluated (holds the lock)."""
        return 0 if job.started else self._queue.index(job) + 1

    def _made(self, verdict: GateVerdict, reply: Reply | None) -> GateVerdict:
        """A verdict the gate made: signed, heard by ``on_verdict`` and given to
        ``reply``."""
        verdict = signed_verdict(verdict, self._key)
        self.on_verdict(verdict)
        if reply is not None:
            reply(verdict)
        return verdict

    @property
    def queue_length(self) -> int:
        return len(self._queue)

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        with self._lock:
            self._ready.notify_all()
        self._worker.join(timeout)

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._stop.is_set():
                    self._ready.wait(0.5)
                if self._stop.is_set():
                    return
                job = self._queue.popleft()
                job.started = True
                waiting = [(self._position(j), j) for j in self._queue]
                watchers = [p for _, p in job.waiters if p is not None]
            self.busy_with = job.candidate_id
            for position, other in waiting:   # everyone behind moved up one place
                for _, p in list(other.waiters):
                    if p is not None:
                        p(position, 0, self.rollouts)
            self._answer(job, self._judge(job, watchers))
            self.busy_with = None

    def _judge(self, job: _Job, watchers: list[Progress]) -> GateVerdict:
        """The verdict on one job's omega (evaluation errors never certify)."""
        cid, omega = job.candidate_id, job.omega

        def progress(done: int, total: int) -> None:
            for p in watchers:
                p(0, done, total)

        t0 = time.perf_counter()
        try:
            ev = self.evaluate(omega, progress=progress)
        except Exception as exc:  # the gate must answer, and never certify on error
            return GateVerdict(cid, VerdictStatus.REJECTED, f"evaluation failed: {exc!r}",
                               tuple(omega), None, time.perf_counter() - t0)
        seconds = time.perf_counter() - t0
        if ev.safe:
            cert = issue_certificate(self._key, omega, candidate_id=cid, now=self.clock(),
                                     validity_s=self.validity_s, model_id=self.model_id)
            return GateVerdict(cid, VerdictStatus.SAFE, "safe in every variant",
                               tuple(omega), ev, seconds, cert)
        return GateVerdict(cid, VerdictStatus.UNSAFE,
                           f"unsafe: {ev.event} in variant {ev.failing_variant}",
                           tuple(omega), ev, seconds)

    def _answer(self, job: _Job, verdict: GateVerdict) -> None:
        """The job's verdict: remembered (unless the evaluation failed: a retry may
        succeed), made once, and given to every submission waiting for it."""
        verdict = signed_verdict(verdict, self._key)
        with self._lock:
            self.processed += 1
            del self._jobs[job.candidate_id]
            if verdict.evaluation is not None:
                self._judged[job.candidate_id] = verdict
                while len(self._judged) > REMEMBERED_IDS:
                    self._judged.popitem(last=False)
            waiters = list(job.waiters)
        self.on_verdict(verdict)
        for reply, _ in waiters:
            if reply is not None:
                reply(verdict)


def _best_effort_id(candidate: object) -> str:
    """The candidate id of a rejected candidate if it can be read, else :data:`UNKNOWN_ID`."""
    try:
        return bounded_str(getattr(candidate, "candidate_id", None), "candidate_id")
    except InputError:
        return UNKNOWN_ID
