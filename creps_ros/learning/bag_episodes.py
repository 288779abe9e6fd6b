"""``bag_tool episodes``: the learner's episode dataset from a recorded bag.

The learner node publishes every recorded episode on ``/learner/episodes`` (std_msgs/String,
the JSON of :class:`creps_ros.learning.learner.EpisodeRecord`) and the safety gate its
verdicts on ``/safety_gate/verdicts`` (diagnostic_msgs/DiagnosticStatus, ``hardware_id`` =
candidate id, ``values`` = JSON-encoded fields of the verdict). :func:`extract_episodes`
turns a bag into ``episodes.jsonl`` lines in the learner store's format, attaching each
episode's gate verdict by candidate id when the episode does not carry one, so a
:class:`~creps_ros.learning.learner.Learner` whose state directory holds that file runs
``update()`` on the logged real episodes exactly as it would have live.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from creps_ros.bag import msgdefs
from creps_ros.bag.errors import BagError
from creps_ros.bag.reader import BagMessage, BagReader
from creps_ros.learning.store import EPISODE_FIELDS, EPISODE_OPTIONAL

EPISODE_TOPIC = "/learner/episodes"
VERDICT_TOPIC = "/safety_gate/verdicts"


@dataclass
class Extraction:
    episodes: list[dict[str, Any]] = field(default_factory=list)
    verdicts: int = 0
    attached: int = 0
    skipped: list[str] = field(default_factory=list)

    def summary(self) -> str:
        text = (f"{len(self.episodes)} episodes, {self.verdicts} gate verdicts, "
                f"{self.attached} verdicts attached")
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


def _verdict(msg: Any, log_time: int) -> dict[str, Any]:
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


def _episode(text: str) -> dict[str, Any]:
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
                     iteration: int | None = None) -> Extraction:
    bag = BagReader(bag_path)
    if episode_topic not in bag.topics:
        raise BagError(f"the bag has no topic {episode_topic} (topics: "
                       f"{', '.join(sorted(bag.topics)) or 'none'})", bag.path)
    dec = _Decoders()
    res = Extraction()
    raw_eps: list[tuple[int, dict[str, Any]]] = []
    verdicts: dict[str, list[dict[str, Any]]] = {}
    for m in bag.messages(topics={episode_topic, verdict_topic}):
        try:
            msg = dec.decode(m)
            if m.topic == episode_topic:
                raw_eps.append((m.log_time, _episode(msg.data)))
            else:
                v = _verdict(msg, m.log_time)
                verdicts.setdefault(str(v["candidate_id"]), []).append(v)
                res.verdicts += 1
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
            ep["verdict"] = (before or cands)[-1]
            res.attached += 1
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
