"""The learner's state directory: nothing a crash or restart could lose, or count twice.

Layout::

    state_dir/
      state.json         policy, counters, RNG state, the last update's summary: the commit
                         point (one atomic replace per change)
      episodes.jsonl     one line per recorded episode, appended and fsync'ed before the
                         state that counts it is committed
      updates.jsonl      one line per CREPS update, appended after the state that holds it
                         is committed (a missing last line is re-appended from state.json);
                         created empty with the state, so that it marks a learner's directory

Policy and counters change together in one write of ``state.json`` (a temporary file,
fsync, ``os.replace``), so a crash at any point leaves either the state before an update or
the one after it, never a new policy with the old counters. The logs are checked against it
on load: a truncated last line that the state does not count (a write cut short) is dropped
and noted in :attr:`LearnerStore.notes`; anything else that does not fit — a counted episode
missing, a damaged record, a record the update could not use, a ``state.json`` gone from a
directory that has a history — raises :class:`StateError` naming the file and line.

Directories of the earlier layout (``policy.json`` + ``meta.json``) are converted on load.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from creps_ros.common.fileio import atomic_write_text
from creps_ros.core.policies import policy_from_dict
from creps_ros.core.policy_io import PolicyFormatError
from creps_ros.core.upper_policy import UpperLevelPolicy

STATE_FORMAT = "creps_ros.learner_state"
STATE_VERSION = 1
EPISODE_FIELDS = ("episode_id", "candidate_id", "omega", "reward", "constraints", "source",
                  "iteration", "wall_time")
#: optional fields of an episode record and their values when absent
EPISODE_OPTIONAL: dict[str, Any] = {"verdict": None, "extra": {}, "aborted": None}
SOURCES = ("real", "sim")
_COUNTERS = ("iteration", "next_episode_id", "next_candidate", "n_updates")
_FRESH = "move the state directory away to start afresh (its episodes.jsonl can be kept " \
         "as a dataset)"


class StateError(RuntimeError):
    """The state directory is unreadable or inconsistent (the file, the line, what to do)."""


@dataclass(frozen=True)
class LearnerState:
    """What one write of ``state.json`` commits."""

    policy: UpperLevelPolicy
    rng_state: dict[str, Any]
    iteration: int
    next_episode_id: int
    next_candidate: int
    last_update_episode: int
    n_updates: int
    #: the summary of update ``n_updates - 1`` (re-appended to the log if it is missing)
    last_update: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"format": STATE_FORMAT, "version": STATE_VERSION,
                "policy": self.policy.to_dict(), "rng_state": self.rng_state,
                "iteration": self.iteration, "next_episode_id": self.next_episode_id,
                "next_candidate": self.next_candidate,
                "last_update_episode": self.last_update_episode,
                "n_updates": self.n_updates, "last_update": self.last_update}


@dataclass
class _Lines:
    records: list[tuple[int, Any]]      # (1-based line number, decoded JSON)
    partial: int | None                 # line number of an unterminated, unreadable tail
    unterminated: bool                  # the last record lacks its newline


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite_list(v: Any, n: int) -> str | None:
    if not isinstance(v, list) or not all(_is_num(x) for x in v):
        return "is not a list of numbers"
    if len(v) != n:
        return f"has {len(v)} values, expected {n}"
    if not all(math.isfinite(x) for x in v):
        return "holds a non-finite value"
    return None


def check_episode(rec: Any, n_params: int, n_constraints: int) -> str | None:
    """Why ``rec`` is not an episode record an update can use (None if it is)."""
    if not isinstance(rec, dict):
        return f"is a JSON {type(rec).__name__}, not an object"
    missing = [k for k in EPISODE_FIELDS if k not in rec]
    if missing:
        return f"lacks {', '.join(missing)}"
    unknown = sorted(set(rec) - set(EPISODE_FIELDS) - set(EPISODE_OPTIONAL))
    if unknown:
        return f"has unknown fields {', '.join(unknown)}"
    if not _is_int(rec["episode_id"]) or rec["episode_id"] < 0:
        return f"episode_id {rec['episode_id']!r} is not a non-negative integer"
    if not isinstance(rec["candidate_id"], str):
        return "candidate_id is not a string"
    for key, n in (("omega", n_params), ("constraints", n_constraints)):
        why = _finite_list(rec[key], n)
        if why:
            return f"{key} {why}"
    if not _is_num(rec["reward"]) or not math.isfinite(rec["reward"]):
        return f"reward {rec['reward']!r} is not a finite number"
    if rec["source"] not in SOURCES:
        return f"source {rec['source']!r} is not one of {SOURCES}"
    if not _is_int(rec["iteration"]) or rec["iteration"] < 0:
        return f"iteration {rec['iteration']!r} is not a non-negative integer"
    if not _is_num(rec["wall_time"]):
        return "wall_time is not a number"
    if rec.get("verdict") is not None and not isinstance(rec["verdict"], dict):
        return "verdict is neither an object nor null"
    if not isinstance(rec.get("extra", {}), dict):
        return "extra is not an object"
    if rec.get("aborted") is not None and not isinstance(rec["aborted"], str):
        return "aborted is neither a string nor null"
    return None


class LearnerStore:
    def __init__(self, state_dir: str | Path) -> None:
        self.dir = Path(state_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.state_path = self.dir / "state.json"
        self.episodes_path = self.dir / "episodes.jsonl"
        self.updates_path = self.dir / "updates.jsonl"
        #: the earlier layout, converted on load
        self.legacy_policy_path = self.dir / "policy.json"
        self.legacy_meta_path = self.dir / "meta.json"
        #: one line per repair made on load (a dropped partial line, a re-appended update)
        self.notes: list[str] = []

    # ------------------------------------------------------------------ state

    def write_state(self, state: LearnerState) -> None:
        """The commit point: everything in ``state`` becomes durable at once."""
        atomic_write_text(self.state_path, json.dumps(state.to_dict(), sort_keys=True))

    def read_state(self) -> tuple[LearnerState | None, bool]:
        """The committed state, or None for a new directory; the flag says it was read from
        the earlier layout (the caller checks the logs, then commits it as ``state.json``)."""
        if self.state_path.exists():
            return self._parse_state(self._read_json(self.state_path)), False
        if self.legacy_meta_path.exists():
            return self._read_legacy(), True
        history = [p.name for p in (self.legacy_policy_path, self.updates_path) if p.exists()]
        if history:
            raise StateError(
                f"{self.state_path}: missing, but {' and '.join(history)} show this directory "
                f"has a history (the learned policy and counters were in the missing file); "
                f"restore {self.state_path.name} from a backup, or {_FRESH}")
        return None, False

    def mark_history(self) -> None:
        """After the first commit: an (empty) update log marks the directory as a learner's,
        so a ``state.json`` lost later is refused rather than taken for a new directory (one
        holding only ``episodes.jsonl`` is a dataset, e.g. from ``bag_tool episodes``)."""
        if not self.updates_path.exists():
            self.updates_path.touch()

    def drop_legacy_files(self) -> None:
        """After ``state.json`` is committed: the earlier layout's files are stale."""
        for p in (self.legacy_meta_path, self.legacy_policy_path):
            p.unlink(missing_ok=True)

    def _read_json(self, path: Path) -> Any:
        try:
            return json.loads(path.read_bytes().decode("utf-8"))
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise StateError(f"{path}: unreadable ({type(exc).__name__}: {exc}); restore it "
                             f"from a backup, or {_FRESH}") from None
        except OSError as exc:
            raise StateError(f"{path}: cannot read ({exc.strerror})") from None

    def _bad(self, path: Path, why: str) -> StateError:
        return StateError(f"{path}: {why}; restore it from a backup, or {_FRESH}")

    def _policy(self, path: Path, data: Any) -> UpperLevelPolicy:
        if not isinstance(data, dict):
            raise self._bad(path, "the policy is not a JSON object")
        try:
            return policy_from_dict(data)
        except (PolicyFormatError, ValueError, TypeError, KeyError) as exc:
            raise self._bad(path, f"bad policy ({exc})") from None

    def _counters(self, path: Path, data: dict[str, Any], keys: tuple[str, ...]) -> None:
        for k in keys:
            if not _is_int(data.get(k)) or data[k] < 0:
                raise self._bad(path, f"{k} {data.get(k)!r} is not a non-negative integer")
        if not _is_int(data.get("last_update_episode")) or data["last_update_episode"] < -1:
            raise self._bad(path, f"last_update_episode {data.get('last_update_episode')!r} "
                            f"is not an integer >= -1")
        if not isinstance(data.get("rng_state"), dict):
            raise self._bad(path, "rng_state is not an object")

    def _parse_state(self, data: Any) -> LearnerState:
        path = self.state_path
        if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
            raise self._bad(path, f"not a learner state (no format {STATE_FORMAT!r})")
        if data.get("version") != STATE_VERSION:
            raise self._bad(path, f"version {data.get('version')!r} is not {STATE_VERSION}")
        self._counters(path, data, _COUNTERS)
        last = data.get("last_update")
        if last is not None and not isinstance(last, dict):
            raise self._bad(path, "last_update is neither an object nor null")
        if data["n_updates"] > 0 and last is None:
            raise self._bad(path, f"n_updates is {data['n_updates']} but last_update is null")
        return LearnerState(
            policy=self._policy(path, data.get("policy")), rng_state=data["rng_state"],
            iteration=data["iteration"], next_episode_id=data["next_episode_id"],
            next_candidate=data["next_candidate"],
            last_update_episode=data["last_update_episode"], n_updates=data["n_updates"],
            last_update=last)

    def _read_legacy(self) -> LearnerState:
        meta = self._read_json(self.legacy_meta_path)
        if not isinstance(meta, dict):
            raise self._bad(self.legacy_meta_path, "not a JSON object")
        self._counters(self.legacy_meta_path, meta,
                       ("iteration", "next_episode_id", "next_candidate"))
        if not self.legacy_policy_path.exists():
            raise StateError(f"{self.legacy_policy_path}: missing next to "
                             f"{self.legacy_meta_path.name}; restore it from a backup, or "
                             f"{_FRESH}")
        policy = self._policy(self.legacy_policy_path,
                              self._read_json(self.legacy_policy_path))
        n_logged = len(self.read_updates())
        if n_logged != meta["iteration"]:
            raise StateError(
                f"{self.updates_path}: holds {n_logged} updates but "
                f"{self.legacy_meta_path.name} counts {meta['iteration']} (an update of the "
                f"earlier layout was interrupted: policy.json may or may not be that "
                f"update's); check the policy against the last line, fix the counters in "
                f"{self.legacy_meta_path.name}, or {_FRESH}")
        self.notes.append(f"{self.dir}: converted policy.json + meta.json to "
                          f"{self.state_path.name}")
        return LearnerState(
            policy=policy, rng_state=meta["rng_state"], iteration=meta["iteration"],
            next_episode_id=meta["next_episode_id"], next_candidate=meta["next_candidate"],
            last_update_episode=meta["last_update_episode"], n_updates=meta["iteration"])

    # ------------------------------------------------------------------ logs

    def append_jsonl(self, path: Path, record: dict) -> None:
        """One line, fsync'ed; a failed write is cut back so the file stays line-aligned."""
        line = json.dumps(record, sort_keys=True)
        if "\n" in line:
            raise ValueError("records must serialise to one line")
        with open(path, "ab") as fh:
            start = fh.tell()
            try:
                fh.write((line + "\n").encode("utf-8"))
                fh.flush()
                os.fsync(fh.fileno())
            except BaseException:
                try:
                    fh.truncate(start)
                except OSError:
                    pass  # a partial last line: dropped on load, as after a crash
                raise

    def _lines(self, path: Path) -> _Lines:
        try:
            data = path.read_bytes() if path.exists() else b""
        except OSError as exc:
            raise StateError(f"{path}: cannot read ({exc.strerror})") from None
        lines = data.split(b"\n")
        out = _Lines([], None, False)
        for i, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            is_tail = i == len(lines)            # no newline after it
            try:
                out.records.append((i, json.loads(raw.decode("utf-8"))))
                out.unterminated = is_tail
            except (ValueError, UnicodeDecodeError, RecursionError) as exc:
                if is_tail:
                    out.partial = i
                    continue
                raise StateError(f"{path}:{i}: unreadable record ({type(exc).__name__}: "
                                 f"{exc}); fix or delete that line, or restore the file "
                                 f"from a backup") from None
        return out

    def _repair(self, path: Path, keep: list[tuple[int, Any]], lines: _Lines) -> None:
        """Rewrite a log whose tail is partial or unterminated (atomically)."""
        if lines.partial is None and not lines.unterminated:
            return
        text = "".join(json.dumps(r, sort_keys=True) + "\n" for _, r in keep)
        atomic_write_text(path, text)

    def read_episodes(self, n_params: int, n_constraints: int,
                      committed: int | None) -> list[dict[str, Any]]:
        """The episode log, validated; ``committed`` is the state's ``next_episode_id``
        (None: no state yet, every complete record counts). One complete record past the
        committed count (recorded, then the process stopped before committing) is kept."""
        path = self.episodes_path
        lines = self._lines(path)
        first_line: dict[int, int] = {}
        prev = -1
        for i, rec in lines.records:
            why = check_episode(rec, n_params, n_constraints)
            if why:
                raise StateError(f"{path}:{i}: episode record {why}; fix or delete that "
                                 f"line, or restore the file from a backup")
            eid = rec["episode_id"]
            if eid in first_line:
                raise StateError(f"{path}:{i}: duplicate episode_id {eid} (first at line "
                                 f"{first_line[eid]}); delete one of the two lines")
            if eid <= prev:
                raise StateError(f"{path}:{i}: episode_id {eid} after {prev} (ids must "
                                 f"increase); restore the file from a backup")
            first_line[eid] = i
            prev = eid
        if committed is not None:
            beyond = [i for i, r in lines.records if r["episode_id"] >= committed]
            if prev < committed - 1:
                lost = (f"line {lines.partial} is cut short and held one of them"
                        if lines.partial is not None else "they are missing")
                raise StateError(
                    f"{path}: state.json counts episodes up to {committed - 1} as recorded, "
                    f"the log ends at {prev} ({lost}); restore {path.name} from a backup, "
                    f"or {_FRESH}")
            if len(beyond) > 1 or (beyond and lines.records[-1][1]["episode_id"] != committed):
                raise StateError(
                    f"{path}:{beyond[0]}: episodes from id {committed} on are not counted "
                    f"in state.json (at most one, the last, can be after a crash); restore "
                    f"the file from a backup, or {_FRESH}")
            if beyond:
                self.notes.append(f"{path}:{beyond[0]}: episode {committed} was written but "
                                  f"not yet counted when the learner stopped; kept")
        if lines.partial is not None:
            self.notes.append(f"{path}:{lines.partial}: a record cut short by a crash (never "
                              f"acknowledged) was dropped")
        self._repair(path, lines.records, lines)
        return [r for _, r in lines.records]

    def read_jsonl(self, path: Path) -> list[dict[str, Any]]:
        """A log's complete records (an unreadable line before the last raises)."""
        return [r for _, r in self._lines(path).records]

    def read_updates(self) -> list[dict[str, Any]]:
        """The update log's complete records (a partial tail is left for reconcile)."""
        lines = self._lines(self.updates_path)
        for i, rec in lines.records:
            if not isinstance(rec, dict):
                raise StateError(f"{self.updates_path}:{i}: update record is a JSON "
                                 f"{type(rec).__name__}, not an object; fix or delete that "
                                 f"line")
        return [r for _, r in lines.records]

    def reconcile_updates(self, state: LearnerState) -> None:
        """Make the update log hold exactly ``state.n_updates`` lines: the last one is
        re-appended from the state if the process stopped before logging it."""
        path = self.updates_path
        lines = self._lines(path)
        records = self.read_updates()
        for k, rec in enumerate(records):
            if "update_index" in rec and rec["update_index"] != k:
                raise StateError(f"{path}:{lines.records[k][0]}: update_index "
                                 f"{rec['update_index']!r} at position {k} (duplicated or "
                                 f"missing lines); restore the file from a backup")
        n = len(records)
        if n == state.n_updates:
            if lines.partial is not None:
                self.notes.append(f"{path}:{lines.partial}: a record cut short by a crash "
                                  f"(an update never committed) was dropped")
            self._repair(path, lines.records, lines)
            return
        if n == state.n_updates - 1 and state.last_update is not None:
            keep = [*lines.records, (0, state.last_update)]
            atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n"
                                            for _, r in keep))
            self.notes.append(f"{path}: update {n} was committed but not yet logged when the "
                              f"learner stopped; logged from state.json")
            return
        raise StateError(f"{path}: holds {n} updates but state.json counts "
                         f"{state.n_updates}; restore {path.name} from a backup, or {_FRESH}")
