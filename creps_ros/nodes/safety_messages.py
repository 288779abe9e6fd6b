"""Typed messages <-> the pure fields of candidates, verdicts, certificates and episodes.

The signing and verifying code (:mod:`creps_ros.safety`) and the learner's records
(:mod:`creps_ros.learning`) know no ROS types; these functions are the one place where
creps_ros_interfaces messages become their fields and back:

* ``safety_gate/evaluate`` (action EvaluateCandidate) — its goal's PolicyCandidate <->
  :class:`~creps_ros.safety.signing.SignedCandidate`; its result from the gate's
  :class:`~creps_ros.safety.gate.GateVerdict` (:func:`evaluation_result`) and back
  (:func:`verdict_fields`, :func:`result_certificate`);
* ``safety_gate/verdicts`` — GateVerdict (the message) from the gate's
  :class:`~creps_ros.safety.gate.GateVerdict` and its MAC; the signed fields back as
  :class:`~creps_ros.safety.signing.VerdictFields`;
* ``certified_policy`` — Certificate <->
  :class:`~creps_ros.safety.certificate.SignedCertificate` (float64 fields copied as
  they are: the MAC over their ``float.hex`` form verifies on the other side);
* ``learner/episodes`` — EpisodeRecord from
  :class:`~creps_ros.learning.learner_state.EpisodeRecord`.

Messages come from anyone on the domain: the ``*_from_msg`` functions only copy the
fields (sequences as lists) and never raise on their values; the code that reads them
(:func:`~creps_ros.safety.signing.parse_signed_candidate`,
:func:`~creps_ros.safety.signing.verify_verdict`,
:meth:`~creps_ros.safety.certificate.CertificateVerifier.verify`) refuses what it does not
accept with :class:`~creps_ros.common.wire.InputError` or
:class:`~creps_ros.safety.certificate.CertificateError`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from creps_ros_interfaces.action import EvaluateCandidate
from creps_ros_interfaces.msg import Certificate as CertificateMsg
from creps_ros_interfaces.msg import EpisodeRecord as EpisodeRecordMsg
from creps_ros_interfaces.msg import GateVerdict as GateVerdictMsg
from creps_ros_interfaces.msg import Margin, PolicyCandidate
from creps_ros_interfaces.msg import UnsafeEvent as UnsafeEventMsg
from std_msgs.msg import Header

from creps_ros.common.wire import InputError, bounded_str, finite_float
from creps_ros.learning.learner_state import EpisodeRecord
from creps_ros.nodes.fields import constraint_msgs, constraint_vector, duration_msg, time_msg
from creps_ros.nodes.topic_messages import BODY_FRAME
from creps_ros.safety.certificate import SignedCertificate
from creps_ros.safety.gate import GateVerdict
from creps_ros.safety.signing import SignedCandidate, VerdictFields

#: longest figure sequence (omega, constraints, margins) copied from a received verdict
MAX_FIGURES = 64
#: longest verdict reason kept from a received verdict [characters] (not covered by the MAC)
MAX_REASON_CHARS = 200


def _floats(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values]


# ----------------------------------------------------------------- candidates


def candidate_to_msg(c: SignedCandidate) -> PolicyCandidate:
    return PolicyCandidate(candidate_id=str(c.candidate_id), omega=_floats(c.omega),
                           iteration=int(c.iteration), mac=str(c.mac))


def candidate_from_msg(msg: PolicyCandidate) -> SignedCandidate:
    return SignedCandidate(msg.candidate_id, _floats(msg.omega), msg.mac, int(msg.iteration))


# ----------------------------------------------------------------- certificates


def certificate_to_msg(c: SignedCertificate) -> CertificateMsg:
    return CertificateMsg(format=str(c.format), version=int(c.version),
                          omega=_floats(c.omega), verdict=str(c.verdict),
                          candidate_id=str(c.candidate_id), issued_at=float(c.issued_at),
                          expires_at=float(c.expires_at), nonce=str(c.nonce),
                          model_id=str(c.model_id), mac=str(c.mac))


def certificate_from_msg(msg: Any) -> SignedCertificate:
    """The fields of a Certificate message (or of one decoded from a bag: anything with
    the same attributes)."""
    return SignedCertificate(msg.format, int(msg.version), _floats(msg.omega), msg.verdict,
                             msg.candidate_id, float(msg.issued_at), float(msg.expires_at),
                             msg.nonce, msg.model_id, msg.mac)


# ----------------------------------------------------------------- verdicts


def verdict_to_msg(v: GateVerdict) -> GateVerdictMsg:
    """The gate's verdict as published, with the gate's MAC over (candidate id, status)
    (:func:`creps_ros.safety.gate.signed_verdict`). The certificate of a safe verdict is
    not in it: it goes out on ``certified_policy``."""
    ev = v.evaluation
    msg = GateVerdictMsg(candidate_id=v.candidate_id, status=str(v.status),
                         safe=v.status == GateVerdictMsg.STATUS_SAFE, reason=v.reason,
                         omega=[] if v.omega is None else _floats(v.omega),
                         reward=math.nan, seconds=float(v.seconds),
                         mac=v.mac)
    if ev is not None:
        msg.reward = float(ev.reward)
        msg.constraints = constraint_msgs(ev.constraints)
        msg.failing_variant = ev.failing_variant or ""
        msg.event = ev.event or ""
        msg.margins = [Margin(name=str(k), value=float(x)) for k, x in ev.margins.items()]
    return msg


def evaluation_result(v: GateVerdict) -> EvaluateCandidate.Result:
    """The gate's verdict as the result of an ``EvaluateCandidate`` goal: the verdict
    message and, for a safe one, its certificate."""
    result = EvaluateCandidate.Result(verdict=verdict_to_msg(v))
    if v.certificate is not None:
        result.has_certificate = True
        result.certificate = certificate_to_msg(v.certificate)
    return result


def result_certificate(result: Any) -> SignedCertificate | None:
    """The certificate an ``EvaluateCandidate`` result carries, as received (None if it
    says it has none)."""
    return certificate_from_msg(result.certificate) if result.has_certificate else None


def verdict_fields(msg: GateVerdictMsg) -> VerdictFields:
    """The fields a verdict's MAC covers, as received."""
    return VerdictFields(msg.candidate_id, msg.status, msg.mac)


def reported_verdict(msg: GateVerdictMsg, candidate_id: str, status: str) -> GateVerdictMsg:
    """A received verdict whose MAC verified, for a RequestPolicy response: id and status
    as the MAC covers them (``safe`` from the status), the figures as the gate reported
    them where they read (finite numbers, bounded strings and lengths), defaults
    otherwise; the reason cut to :data:`MAX_REASON_CHARS`."""
    out = GateVerdictMsg(candidate_id=candidate_id, status=status,
                         safe=status == GateVerdictMsg.STATUS_SAFE,
                         reason=str(msg.reason)[:MAX_REASON_CHARS], reward=math.nan)

    def numbers(values: Any) -> list[float] | None:
        if len(values) > MAX_FIGURES:
            return None
        try:
            return [finite_float(float(x), "value") for x in values]
        except InputError:
            return None

    omega = numbers(msg.omega)
    if omega is not None:
        out.omega = omega
    if len(msg.constraints) <= MAX_FIGURES:
        try:
            values = constraint_vector(msg.constraints)
            out.constraints = constraint_msgs([finite_float(c, "constraint") for c in values])
        except InputError:
            pass
    for name in ("reward", "seconds"):
        if math.isfinite(getattr(msg, name)):
            setattr(out, name, float(getattr(msg, name)))
    for name in ("failing_variant", "event", "mac"):
        try:
            setattr(out, name, bounded_str(getattr(msg, name), name))
        except InputError:
            pass
    if len(msg.margins) <= MAX_FIGURES:
        try:
            out.margins = [Margin(name=bounded_str(m.name, "margin"),
                                  value=finite_float(float(m.value), "margin"))
                           for m in msg.margins]
        except InputError:
            pass
    return out


# ----------------------------------------------------------------- episodes


def _event_msg(event: Mapping[str, Any]) -> UnsafeEventMsg:
    """One unsafe event of an episode record (a dict as the learner keeps it, which has
    it from an ``unsafe_events`` message: SI units): the fields it has, NaN / zero / empty
    for the others."""
    def number(name: str) -> float:
        value = event.get(name)
        try:
            return finite_float(value, name)
        except InputError:
            return math.nan

    cause = event.get("cause")
    return UnsafeEventMsg(header=Header(stamp=time_msg(number("time")), frame_id=BODY_FRAME),
                          episode_time=duration_msg(number("episode_time")),
                          cause=cause[:128] if isinstance(cause, str) else "",
                          value=number("value"))


def episode_to_msg(rec: EpisodeRecord) -> EpisodeRecordMsg:
    """An episode record as published on ``learner/episodes``.

    ``extra`` has no field of its own: its ``distance``, ``n_events``, ``events`` and
    ``safe_pose_fraction`` (what a real episode measures) go to the fields of those
    names (NaN / 0 / empty when absent: an episode aborted before any measurement);
    anything else in it (the measured ``reward`` of an aborted episode, whose recorded
    reward is 0) stays in the learner's dataset only. ``aborted`` (the reason, or None)
    becomes ``aborted`` + ``abort_reason``; ``verdict`` (None for real episodes) is not
    carried: the gate's verdicts are on ``safety_gate/verdicts``."""
    extra = rec.extra or {}

    def number(name: str) -> float:
        try:
            return finite_float(extra.get(name), name)
        except InputError:
            return math.nan

    n_events = extra.get("n_events", 0)
    return EpisodeRecordMsg(
        episode_id=int(rec.episode_id), candidate_id=rec.candidate_id,
        omega=_floats(rec.omega), reward=float(rec.reward),
        constraints=constraint_msgs(rec.constraints), source=rec.source,
        iteration=int(rec.iteration), wall_time=time_msg(float(rec.wall_time)),
        aborted=rec.aborted is not None, abort_reason=rec.aborted or "",
        distance=number("distance"),
        n_events=min(n_events, 2**32 - 1) if isinstance(n_events, int) and n_events >= 0 else 0,
        events=[_event_msg(e) for e in extra.get("events", []) if isinstance(e, Mapping)],
        safe_pose_fraction=number("safe_pose_fraction"))


__all__ = ["MAX_FIGURES", "MAX_REASON_CHARS", "candidate_from_msg", "candidate_to_msg",
           "certificate_from_msg", "certificate_to_msg", "episode_to_msg",
           "evaluation_result", "reported_verdict", "result_certificate", "verdict_fields",
           "verdict_to_msg"]
