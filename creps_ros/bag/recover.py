"""``bag_tool reindex``: make a bag whose recorder died readable again.

A recorder killed with SIGKILL (or a power cut) leaves its current ``.mcap`` without summary
and footer, possibly ending in the middle of a chunk, and a ``metadata.yaml`` from its last
periodic refresh. :func:`reindex` walks every file record by record (streaming, no index
needed), keeps every complete record before the damage, rewrites unfinished or damaged files
with a proper summary (through a temporary file, then an atomic rename) and regenerates
``metadata.yaml`` from what the files actually contain. Only the chunk being written when
the process died is lost (or any chunk whose data no longer matches its CRC).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Metadata, Schema
from mcap.writer import Writer as McapWriter

from creps_ros.bag.errors import BagError
from creps_ros.bag.mcapio import REINDEX_HINT, McapScanner, Msg
from creps_ros.bag.metadata import METADATA_FILE, BagMetadata, FileMeta, TopicMeta
from creps_ros.bag.reader import mcap_files, topic_from_channel
from creps_ros.bag.writer import COMPRESSION, LIBRARY


@dataclass
class FileReport:
    path: Path
    action: str                 # "ok", "rewritten", "unreadable, renamed to ..."
    messages: int = 0
    dropped_bytes: int = 0
    problems: list[tuple[int, str]] = field(default_factory=list)

    def line(self) -> str:
        text = f"{self.path.name}: {self.action}, {self.messages} messages"
        if self.dropped_bytes:
            text += f", {self.dropped_bytes} trailing bytes dropped"
        for off, why in self.problems:
            why = why.replace(f" ({REINDEX_HINT})", "").replace(f"; {REINDEX_HINT}", "")
            text += f"; offset {off}: {why}"
        return text


@dataclass
class _Stats:
    first: int | None = None
    last: int = 0
    count: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)

    def add(self, topic: str, t: int) -> None:
        self.first = t if self.first is None else min(self.first, t)
        self.last = max(self.last, t)
        self.count += 1
        self.per_topic[topic] = self.per_topic.get(topic, 0) + 1


def _scan_ok(path: Path) -> tuple[bool, McapScanner, _Stats]:
    """Strict scan of a whole file: (clean, scanner, stats)."""
    sc = McapScanner(path, strict=False, sort_chunks=False)
    st = _Stats()
    for rec in sc.records():
        if isinstance(rec, Msg):
            c = sc.channels.get(rec.channel_id)
            st.add(c.topic if c else "?", rec.log_time)
    return sc.complete and not sc.problems, sc, st


def _rewrite(path: Path, compression: str) -> tuple[McapScanner, _Stats]:
    """Copy every good record of ``path`` into a new file with a summary; replace it."""
    tmp = path.with_name(f".{path.name}.reindex.tmp")
    sc = McapScanner(path, strict=False, sort_chunks=False)
    st = _Stats()
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    with open(tmp, "wb") as fh:
        w = McapWriter(fh, compression=COMPRESSION[compression])
        started = False
        for rec in sc.records():
            if not started:
                w.start(profile=sc.profile or "ros2", library=sc.library or LIBRARY)
                started = True
            if isinstance(rec, Schema):
                schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channel_map[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0),
                    dict(rec.metadata))
            elif isinstance(rec, Msg):
                cid = channel_map.get(rec.channel_id)
                if cid is None:
                    sc.problems.append((-1, f"message on unknown channel {rec.channel_id} "
                                            "dropped"))
                    continue
                w.add_message(cid, rec.log_time, bytes(rec.data), rec.publish_time,
                              rec.sequence)
                st.add(sc.channels[rec.channel_id].topic, rec.log_time)
            elif isinstance(rec, Metadata):
                if rec.name != "rosbag2":       # stale; a fresh one is not needed to read
                    w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                 rec.data)
        if not started:
            w.start(profile="ros2", library=LIBRARY)
        w.finish()
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return sc, st


def reindex(bag_dir: str | Path, compression: str = "zstd") -> tuple[BagMetadata,
                                                                      list[FileReport]]:
    """Repair every ``.mcap`` of ``bag_dir`` and rewrite ``metadata.yaml``."""
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError("not a directory", bag_dir)
    old: BagMetadata | None = None
    meta_path = bag_dir / METADATA_FILE
    if meta_path.exists():
        try:
            old = BagMetadata.load(meta_path)
        except BagError:
            old = None              # regenerated from the files below
    files = mcap_files(bag_dir)
    if old is not None:             # keep metadata order; add files it never listed
        listed = [bag_dir / Path(f.path).name for f in old.files]
        files = [p for p in listed if p in files] + [p for p in files if p not in listed]
    if not files:
        raise BagError("no .mcap files to reindex", bag_dir)

    reports: list[FileReport] = []
    file_metas: list[FileMeta] = []
    topics: dict[str, TopicMeta] = {}
    total = _Stats()
    for path in files:
        try:
            clean, sc, st = _scan_ok(path)
        except BagError as exc:         # bad magic, empty: nothing to keep, move it aside
            aside = path.with_name(path.name + ".unreadable")
            os.replace(path, aside)
            reports.append(FileReport(path, f"unreadable, renamed to {aside.name}",
                                      problems=[(exc.offset or 0, exc.reason)]))
            continue
        report = FileReport(path, "ok", st.count)
        if not clean:
            size = path.stat().st_size
            sc, st = _rewrite(path, compression)
            report = FileReport(path, "rewritten", st.count,
                                dropped_bytes=max(0, size - sc.valid_end) if not sc.complete
                                else 0, problems=list(sc.problems))
        reports.append(report)
        for c in sc.channels.values():
            t = topic_from_channel(c, sc.schemas)
            if t.name not in topics:
                topics[t.name] = t
        file_metas.append(FileMeta(path.name, st.first or 0,
                                   (st.last - st.first) if st.first is not None else 0,
                                   st.count))
        for name, n in st.per_topic.items():
            total.per_topic[name] = total.per_topic.get(name, 0) + n
        if st.first is not None:
            total.first = st.first if total.first is None else min(total.first, st.first)
            total.last = max(total.last, st.last)
        total.count += st.count

    if old is not None:                 # the recorder's view of QoS / hashes wins if richer
        for t in old.topics:
            new = topics.get(t.name)
            if new is None:
                continue
            new.offered_qos_profiles = new.offered_qos_profiles or t.offered_qos_profiles
            new.type_description_hash = new.type_description_hash or t.type_description_hash
            new.type = new.type or t.type
    for t in topics.values():
        t.message_count = total.per_topic.get(t.name, 0)
    meta = BagMetadata(
        files=file_metas, topics=list(topics.values()),
        starting_time=total.first or (old.starting_time if old else 0),
        duration=(total.last - total.first) if total.first is not None else 0,
        message_count=total.count,
        custom_data=old.custom_data if old else None,
        ros_distro=(old.ros_distro if old and old.ros_distro else "jazzy"))
    meta.save(bag_dir)
    return meta, reports
