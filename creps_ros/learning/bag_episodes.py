"""``bag_tool episodes``: the learner's episode dataset from a recorded bag.

The learner node publishes every recorded episode on ``/learner/episodes``
(creps_ros_interfaces/EpisodeRecord), the safety gate its verdicts on
``/safety_gate/verdicts`` (GateVerdict) and, for a safe one, the certificate on
``/certified_policy`` (Certificate; GateVerdict has no certificate field).
:func:`extract_episodes` turns a bag into ``episodes.jsonl`` lines in the learner store's
format, attaching each episode's gate verdict by candidate id when the episode does not
carry one, and to a safe verdict the certificates logged for its candidate (as their
fields: ``verdict["certificate"]``, and any further ones in
``verdict["other_certificates"]``, for ``bag_tool episodes --key`` to verify), so a
:class:`~creps_ros.learning.learner_state.Learner` whose state directory holds that file runs
``update()`` on the logged real episodes exactly as it would have live.

From an EpisodeRecord message the record's ``extra`` is rebuilt from the fields the
message has (``distance``, ``n_events``, ``events``, ``safe_pose_fraction``; none of
them when the episode was aborted before any measurement); what the message does not
carry (the measured reward of an aborted episode, event fields beyond UnsafeEvent's) is
not in the bag. ``update()`` reads neither. Bags of earlier versions are read too:
std_msgs/String JSON episodes, diagnostic_msgs/DiagnosticStatus verdicts with the
certificate among their values, and the first typed messages (constraints as an unnamed
``float64[]``, times as ``float64`` seconds, a tip-over's tilt in degrees, which is
converted to the radians of today's UnsafeEvent). Messages are decoded from the
definitions stored in the bag (mcap_ros2's dynamic decoder); one that does not decode or
read is skipped and reported, the rest kept.
"""

from __future__ import annotations

import copy
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from creps_ros.bag import msgdefs
from creps_ros.bag.errors import BagError
from creps_ros.bag.reader import BagMessage, BagReader
from creps_ros.common.stamps import seconds_of
from creps_ros.core.task import constraints_by_name
from creps_ros.learning.store import EPISODE_FIELDS, EPISODE_OPTIONAL

STRING = "std_msgs/msg/String"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"

EPISODE_TOPIC = "/learner/episodes"
VERDICT_TOPIC = "/safety_gate/verdicts"
CERTIFICATE_TOPIC = "/certified_policy"
#: certificates kept per candidate id (the gate issues one; others are anyone's)
MAX_CERTIFICATES_PER_ID = 8


@dataclass
class Extraction:
    episodes: list[dict[str, Any]] = field(default_factory=list)
    verdicts: int = 0
    attached: int = 0
    certificates: int = 0
    certificates_attached: int = 0
    skipped: list[str] = field(default_factory=list)

    def summary(self) -> str:
        text = (f"{len(self.episodes)} episodes, {self.verdicts} gate verdicts, "
                f"{self.attached} verdicts attached")
        if self.certificates:
            text += (f", {self.certificates} certificates, "
                     f"{self.certificates_attached} attached")
        if self.skipped:
            text += f", {len(self.skipped)} messages skipped"
        return text


class _Decoders:
    """CDR decoders per type from the bag's schema (or the installed definition)."""

    def __init__(self) -> None:
        self._cache: dict[str, Callable[[bytes], Any]] = {}

    def decode(self, m: BagMessage) -> Any:
        fn = self._cache.get(m.type)
        if fn is None:
            from mcap_ros2._dynamic import generate_dynamic

            text = m.definition
            if not text.strip():
                try:
                    text = msgdefs.full_definition(m.type)
                except (msgdefs.DefinitionNotFound, ValueError):
                    raise BagError(f"no definition for {m.type} (topic {m.topic}) in the bag "
                                   "or the environment", m.file) from None
            fn = generate_dynamic(m.type, text)[m.type]
            self._cache[m.type] = fn
        return fn(m.data)


def _floats(values: Any) -> list[float]:
    return [float(v) for v in values]


def _number(value: Any) -> float | None:
    """A float field as JSON keeps it: None for NaN / inf (no JSON number)."""
    x = float(value)
    return x if math.isfinite(x) else None


def _seconds(value: Any) -> float | None:
    """A time field in seconds: a builtin_interfaces Time or Duration, or the ``float64``
    seconds of earlier versions; None for NaN / inf."""
    return seconds_of(value) if hasattr(value, "sec") else _number(value)


def _constraints(values: Any) -> list[float]:
    """A constraint vector from named ``ConstraintValue``s, or from the unnamed
    ``float64[]`` of earlier versions (already in ``CONSTRAINT_NAMES`` order)."""
    values = list(values)
    if values and hasattr(values[0], "name"):
        return constraints_by_name((str(v.name), float(v.value)) for v in values)
    return _floats(values)


#: the unsafe event cause whose value earlier versions gave in degrees
TIP_OVER = "tip_over"


def _event(e: Any) -> dict[str, Any]:
    """An UnsafeEvent as the learner keeps it: ``time`` [s], ``episode_time`` [s],
    ``cause``, ``value`` (SI: a tip-over's tilt in radians)."""
    cause, value = str(e.cause), _number(e.value)
    if hasattr(e, "header"):
        time = _seconds(e.header.stamp)
    else:                               # earlier versions: float seconds, tilt in degrees
        time = _number(e.time)
        if cause == TIP_OVER and value is not None:
            value = math.radians(value)
    fields = (("time", time), ("episode_time", _seconds(e.episode_time)), ("cause", cause),
              ("value", value))
    return {k: v for k, v in fields if v is not None}


def _typed_verdict(msg: Any, log_time: int) -> dict[str, Any]:
    """A GateVerdict message as the learner's store keeps a verdict (JSON-able)."""
    return {"candidate_id": str(msg.candidate_id), "status": str(msg.status),
            "safe": bool(msg.safe), "reason": str(msg.reason), "omega": _floats(msg.omega),
            "reward": _number(msg.reward), "constraints": _constraints(msg.constraints),
            "failing_variant": str(msg.failing_variant) or None,
            "event": str(msg.event) or None,
            "margins": {str(m.name): float(m.value) for m in msg.margins},
            "seconds": _number(msg.seconds), "mac": str(msg.mac), "stamp_ns": int(log_time)}


def _certificate_fields(msg: Any) -> dict[str, Any]:
    """A Certificate message's fields, floats exact (JSON numbers round-trip a float64):
    what :class:`creps_ros.safety.certificate.SignedCertificate` reads back."""
    return {"format": str(msg.format), "version": int(msg.version),
            "omega": _floats(msg.omega), "verdict": str(msg.verdict),
            "candidate_id": str(msg.candidate_id), "issued_at": float(msg.issued_at),
            "expires_at": float(msg.expires_at), "nonce": str(msg.nonce),
            "model_id": str(msg.model_id), "mac": str(msg.mac)}


def _verdict(msg: Any, log_time: int) -> dict[str, Any]:
    """A DiagnosticStatus verdict of earlier versions (JSON-encoded values)."""
    out: dict[str, Any] = {}
    for kv in msg.values:
        try:
            out[kv.key] = json.loads(kv.value)
        except (json.JSONDecodeError, TypeError):
            out[kv.key] = kv.value
    out.setdefault("candidate_id", msg.hardware_id)
    out["reason"] = msg.message
    out["level"] = int(msg.level[0] if isinstance(msg.level, bytes | bytearray | list)
                       else msg.level)
    out["stamp_ns"] = int(log_time)
    return out


def _typed_episode(msg: Any) -> dict[str, Any]:
    """An EpisodeRecord message as a record of the learner's store (see the module
    docstring for ``extra``)."""
    extra: dict[str, Any] = {}
    distance, fraction = _number(msg.distance), _number(msg.safe_pose_fraction)
    events = [_event(e) for e in msg.events]
    if distance is not None or fraction is not None or msg.n_events or events:
        extra = {"distance": distance, "events": events, "n_events": int(msg.n_events),
                 "safe_pose_fraction": fraction}
        extra = {k: v for k, v in extra.items() if v is not None}
    rec = {"episode_id": int(msg.episode_id), "candidate_id": str(msg.candidate_id),
           "omega": _floats(msg.omega), "reward": float(msg.reward),
           "constraints": _constraints(msg.constraints), "source": str(msg.source),
           "iteration": int(msg.iteration), "wall_time": _seconds(msg.wall_time),
           "verdict": None, "extra": extra,
           "aborted": (str(msg.abort_reason) or "aborted") if msg.aborted else None}
    if rec["wall_time"] is None or not all(
            math.isfinite(v) for v in (rec["reward"], *rec["omega"], *rec["constraints"])):
        raise ValueError("a reward, omega, constraint or wall time that is not finite")
    return rec


def _episode(text: str) -> dict[str, Any]:
    """A std_msgs/String episode of earlier versions (the record's JSON)."""
    rec = json.loads(text)
    if not isinstance(rec, dict):
        raise ValueError("not a JSON object")
    missing = [k for k in EPISODE_FIELDS if k not in rec]
    if missing:
        raise ValueError(f"missing {', '.join(missing)}")
    out = {k: rec[k] for k in EPISODE_FIELDS}
    for k, default in EPISODE_OPTIONAL.items():
        out[k] = rec[k] if k in rec else copy.copy(default)
    out["episode_id"] = int(out["episode_id"])
    out["iteration"] = int(out["iteration"])
    out["omega"] = [float(v) for v in out["omega"]]
    out["constraints"] = [float(v) for v in out["constraints"]]
    out["reward"] = float(out["reward"])
    out["wall_time"] = float(out["wall_time"])
    if out["extra"] is None:
        out["extra"] = {}
    return out


def extract_episodes(bag_path: str | Path, episode_topic: str = EPISODE_TOPIC,
                     verdict_topic: str = VERDICT_TOPIC, source: str | None = None,
                     iteration: int | None = None,
                     certificate_topic: str = CERTIFICATE_TOPIC) -> Extraction:
    bag = BagReader(bag_path)
    if episode_topic not in bag.topics:
        raise BagError(f"the bag has no topic {episode_topic} (topics: "
                       f"{', '.join(sorted(bag.topics)) or 'none'})", bag.path)
    dec = _Decoders()
    res = Extraction()
    raw_eps: list[tuple[int, dict[str, Any]]] = []
    verdicts: dict[str, list[dict[str, Any]]] = {}
    certificates: dict[str, list[dict[str, Any]]] = {}
    for m in bag.messages(topics={episode_topic, verdict_topic, certificate_topic}):
        try:
            msg = dec.decode(m)
            if m.topic == episode_topic:
                raw_eps.append((m.log_time, _episode(msg.data) if m.type == STRING
                                else _typed_episode(msg)))
            elif m.topic == verdict_topic:
                v = (_verdict(msg, m.log_time) if m.type == DIAGNOSTIC_STATUS
                     else _typed_verdict(msg, m.log_time))
                verdicts.setdefault(str(v["candidate_id"]), []).append(v)
                res.verdicts += 1
            else:
                c = _certificate_fields(msg)
                kept = certificates.setdefault(c["candidate_id"], [])
                if len(kept) < MAX_CERTIFICATES_PER_ID:
                    kept.append(c)
                res.certificates += 1
        except BagError:
            raise
        except Exception as exc:  # one bad message must not lose the rest
            res.skipped.append(f"{m.topic} at {m.log_time}: {type(exc).__name__}: {exc}")
    seen: set[int] = set()
    for log_time, ep in sorted(raw_eps, key=lambda e: e[1]["episode_id"]):
        if ep["episode_id"] in seen:
            res.skipped.append(f"{episode_topic}: duplicate episode_id {ep['episode_id']}")
            continue
        if source is not None and ep["source"] != source:
            continue
        if iteration is not None and ep["iteration"] != iteration:
            continue
        seen.add(ep["episode_id"])
        cands = verdicts.get(str(ep["candidate_id"]), [])
        if ep["verdict"] is None and cands:
            before = [v for v in cands if v["stamp_ns"] <= log_time]
            ep["verdict"] = dict((before or cands)[-1])
            res.attached += 1
        certs = certificates.get(str(ep["candidate_id"]), [])
        verdict = ep["verdict"]
        if (certs and isinstance(verdict, dict) and verdict.get("status") == "safe"
                and verdict.get("certificate") is None):
            verdict["certificate"] = certs[0]
            if len(certs) > 1:
                verdict["other_certificates"] = certs[1:]
            res.certificates_attached += 1
        res.episodes.append(ep)
    return res


def write_jsonl(records: list[dict[str, Any]], out: str | Path, force: bool = False) -> Path:
    """One JSON object per line, as :class:`~creps_ros.learning.store.LearnerStore` appends
    them (sorted keys), written to a temporary file and renamed."""
    out = Path(out)
    if out.exists() and not force:
        raise BagError("already exists (use --force to replace it)", out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        for r in records:
            fh.write(json.dumps(r, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out)
    return out
