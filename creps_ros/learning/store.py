"""The learner's state directory: nothing a crash or restart could lose.

Layout::

    state_dir/
      policy.json        current upper-level policy (versioned JSON, atomic replace)
      meta.json          counters, phase, RNG state (atomic replace)
      episodes.jsonl     one line per recorded episode, appended and fsync'ed
      updates.jsonl      one line per CREPS update, appended and fsync'ed

Whole-file writes go to a temporary file in the same directory, are fsync'ed and
``os.replace``d, so a reader sees the old or the new version, never half of one.
Append-only logs are fsync'ed per line; a process killed in the middle of a line
leaves a truncated last line, which :meth:`LearnerStore.read_jsonl` reports and
skips (the episode it held was never acknowledged).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from creps_ros.common.fileio import atomic_write_text


class StateError(RuntimeError):
    """The state directory holds something unreadable (file and line named)."""


class LearnerStore:
    def __init__(self, state_dir: str | Path) -> None:
        self.dir = Path(state_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.policy_path = self.dir / "policy.json"
        self.meta_path = self.dir / "meta.json"
        self.episodes_path = self.dir / "episodes.jsonl"
        self.updates_path = self.dir / "updates.jsonl"
        self.skipped_lines: list[str] = []

    # ------------------------------------------------------------------ whole files

    def write_json(self, path: Path, obj: Any) -> None:
        atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True))

    def read_json(self, path: Path) -> Any | None:
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise StateError(f"{path}: unreadable ({exc})") from exc

    # ------------------------------------------------------------------ logs

    def append_jsonl(self, path: Path, record: dict) -> None:
        line = json.dumps(record, sort_keys=True)
        if "\n" in line:
            raise ValueError("records must serialise to one line")
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def read_jsonl(self, path: Path) -> list[dict]:
        """All complete records; a truncated last line is skipped and noted."""
        if not path.exists():
            return []
        data = path.read_bytes()
        records = []
        lines = data.split(b"\n")
        for i, raw in enumerate(lines):
            if not raw.strip():
                continue
            try:
                records.append(json.loads(raw.decode("utf-8")))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                last = i == len(lines) - 1 or not any(x.strip() for x in lines[i + 1:])
                if last:
                    self.skipped_lines.append(f"{path.name}:{i + 1} (truncated, skipped)")
                    continue
                raise StateError(f"{path}:{i + 1}: corrupt record ({exc})") from exc
        return records

    def repair_jsonl(self, path: Path) -> None:
        """Drop a truncated last line so new appends start on a clean line."""
        if not path.exists():
            return
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            atomic_write_text(path, data[:cut].decode("utf-8"))
