"""``bag_tool info``: what a bag holds, in the layout of ``ros2 bag info``."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from creps_ros.bag.errors import BagError
from creps_ros.bag.mcapio import McapScanner, Msg, has_footer, read_summary
from creps_ros.bag.reader import BagReader, topic_from_channel


@dataclass
class BagInfo:
    path: Path
    files: list[tuple[str, int, bool]]        # name, size [bytes], finished
    storage: str
    ros_distro: str
    start: int
    end: int
    message_count: int
    topics: list[dict[str, Any]] = field(default_factory=list)
    source: str = "metadata.yaml"             # or "files"
    warnings: list[str] = field(default_factory=list)

    @property
    def duration(self) -> int:
        return max(0, self.end - self.start) if self.message_count else 0

    @property
    def size(self) -> int:
        return sum(s for _, s, _ in self.files)

    def as_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "files": [
            {"path": n, "size": s, "finished": f} for n, s, f in self.files],
            "size": self.size, "storage": self.storage, "ros_distro": self.ros_distro,
            "start_ns": self.start, "end_ns": self.end, "duration_ns": self.duration,
            "message_count": self.message_count, "topics": self.topics,
            "source": self.source, "warnings": self.warnings}


def _stamp(ns: int) -> str:
    t = dt.datetime.fromtimestamp(ns / 1e9)
    return f"{t.strftime('%b %d %Y %H:%M:%S')}.{ns % 10**9:09d} ({ns // 10**9}.{ns % 10**9:09d})"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def bag_info(path: str | Path, scan: bool = False) -> BagInfo:
    """From metadata.yaml when present and the files are finished; otherwise (or with
    ``scan``) from the files' summaries, reading unfinished files record by record."""
    bag = BagReader(path, check=False)
    finished = {f: has_footer(f) for f in bag.files}
    files = [(f.name, f.stat().st_size, finished[f]) for f in bag.files]
    warnings = [f"{f.name}: unfinished (no footer); run 'bag_tool reindex' to make it "
                "readable" for f, ok in finished.items() if not ok]
    meta = bag.metadata
    if meta is not None and not scan and all(finished.values()) and not bag._unlisted:
        return BagInfo(bag.path, files, meta.storage_identifier, meta.ros_distro,
                       meta.starting_time, meta.end_time, meta.message_count,
                       [{"name": t.name, "type": t.type, "count": t.message_count,
                         "serialization_format": t.serialization_format,
                         "qos": t.offered_qos_profiles} for t in meta.topics],
                       "metadata.yaml", warnings)
    counts: dict[str, int] = {}
    types: dict[str, tuple[str, str, list]] = {}
    lo, hi, total = None, 0, 0
    for f in bag.files:
        s = read_summary(f) if finished[f] else None
        if s is not None and s.statistics is not None and s.channels:
            for c in s.channels.values():
                t = topic_from_channel(c, s.schemas)
                types.setdefault(t.name, (t.type, t.serialization_format,
                                          t.offered_qos_profiles))
                counts[t.name] = counts.get(t.name, 0) + s.statistics.channel_message_counts.get(
                    c.id, 0)
            if s.statistics.message_count:
                lo = s.statistics.message_start_time if lo is None else min(
                    lo, s.statistics.message_start_time)
                hi = max(hi, s.statistics.message_end_time)
                total += s.statistics.message_count
            continue
        sc = McapScanner(f, strict=False, sort_chunks=False)
        for rec in sc.records():
            if isinstance(rec, Msg):
                c = sc.channels.get(rec.channel_id)
                name = c.topic if c else f"<channel {rec.channel_id}>"
                counts[name] = counts.get(name, 0) + 1
                lo = rec.log_time if lo is None else min(lo, rec.log_time)
                hi = max(hi, rec.log_time)
                total += 1
        for c in sc.channels.values():
            t = topic_from_channel(c, sc.schemas)
            types.setdefault(t.name, (t.type, t.serialization_format, t.offered_qos_profiles))
        for off, why in sc.problems:
            warnings.append(f"{f.name}: offset {off}: {why}")
    topics = [{"name": n, "type": types.get(n, ("?", "cdr", []))[0], "count": counts.get(n, 0),
               "serialization_format": types.get(n, ("?", "cdr", []))[1],
               "qos": types.get(n, ("?", "cdr", []))[2]} for n in {**types, **counts}]
    return BagInfo(bag.path, files, "mcap", meta.ros_distro if meta else "", lo or 0, hi,
                   total, topics, "files", warnings)


def format_info(info: BagInfo) -> str:
    label = 19
    lines = []
    for i, (name, size, _) in enumerate(info.files):
        lines.append(f"{'Files:' if i == 0 else '':<{label}}{name} ({_size(size)})")
    lines += [
        f"{'Bag size:':<{label}}{_size(info.size)}",
        f"{'Storage id:':<{label}}{info.storage}",
        f"{'ROS Distro:':<{label}}{info.ros_distro or 'unknown'}",
        f"{'Duration:':<{label}}{info.duration / 1e9:.9f}s",
    ]
    if info.message_count:
        lines += [f"{'Start:':<{label}}{_stamp(info.start)}",
                  f"{'End:':<{label}}{_stamp(info.end)}"]
    lines.append(f"{'Messages:':<{label}}{info.message_count}")
    width = max((len(t["name"]) for t in info.topics), default=0)
    twidth = max((len(t["type"]) for t in info.topics), default=0)
    for i, t in enumerate(sorted(info.topics, key=lambda t: t["name"])):
        lines.append(f"{'Topic information:' if i == 0 else '':<{label}}"
                     f"Topic: {t['name']:<{width}} | Type: {t['type']:<{twidth}} | "
                     f"Count: {t['count']} | Serialization Format: "
                     f"{t['serialization_format']}")
    if not info.topics:
        lines.append(f"{'Topic information:':<{label}}(none)")
    lines.append(f"{'Source:':<{label}}{info.source}")
    lines += [f"warning: {w}" for w in info.warnings]
    return "\n".join(lines)


__all__ = ["BagError", "BagInfo", "bag_info", "format_info"]
