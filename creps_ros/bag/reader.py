"""Reading rosbag2 MCAP bags: a directory (``metadata.yaml`` + ``*.mcap``) or one ``.mcap``.

::

    bag = BagReader("out/run1")            # BagError (one line: file, offset) if unreadable
    bag.topics                              # {name: TopicMeta}
    for m in bag.messages(topics={"/imu"}):
        m.topic, m.type, m.log_time, m.publish_time, m.data   # data: CDR bytes

Files are read in order and each file record by record; the messages of a chunk come out in
log-time order. A file that was never finished (no footer: the recorder was killed) is an
error naming the file, with the hint to run ``bag_tool reindex``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from creps_ros.bag.errors import BagError
from creps_ros.bag.mcapio import REINDEX_HINT, McapScanner, Msg, has_footer, read_summary
from creps_ros.bag.metadata import METADATA_FILE, BagMetadata, FileMeta, TopicMeta
from creps_ros.bag.qos import parse_profiles


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    file: Path
    definition: str = ""      # the file's schema text for the type (may be empty)


_INDEX = re.compile(r"_(\d+)\.mcap$")


def mcap_files(bag_dir: Path) -> list[Path]:
    """``*.mcap`` in a directory, by split index (``name_2`` before ``name_10``)."""
    def key(p: Path):
        m = _INDEX.search(p.name)
        return (int(m.group(1)) if m else -1, p.name)

    return sorted((p for p in bag_dir.glob("*.mcap") if p.is_file()), key=key)


def topic_from_channel(channel, schemas) -> TopicMeta:
    schema = schemas.get(channel.schema_id)
    return TopicMeta(
        name=channel.topic, type=schema.name if schema is not None else "",
        offered_qos_profiles=parse_profiles(channel.metadata.get("offered_qos_profiles")),
        type_description_hash=channel.metadata.get("topic_type_hash", ""),
        serialization_format=channel.message_encoding)


class BagReader:
    def __init__(self, path: str | Path, check: bool = True) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError("no such file or directory", self.path)
        self.metadata: BagMetadata | None = None
        self._unlisted = False
        if self.path.is_dir():
            self.dir = self.path
            meta_path = self.dir / METADATA_FILE
            if meta_path.exists():
                self.metadata = BagMetadata.load(meta_path)
                if self.metadata.storage_identifier != "mcap":
                    raise BagError(f"storage {self.metadata.storage_identifier!r} is not "
                                   "supported (only mcap)", meta_path)
                if self.metadata.compression_mode:
                    raise BagError(f"rosbag2 {self.metadata.compression_mode}-level "
                                   "compression is not supported (MCAP chunk compression is)",
                                   meta_path)
                self.files = [self.dir / Path(f.path).name for f in self.metadata.files]
                missing = [p for p in self.files if not p.exists()]
                if missing:
                    raise BagError(f"listed in {METADATA_FILE} but missing", missing[0])
                unlisted = [p for p in mcap_files(self.dir) if p not in self.files]
                self._unlisted = bool(unlisted)
                if unlisted:
                    # a split the final metadata never saw (killed recorder): read it too
                    self.files += unlisted
            else:
                self.files = mcap_files(self.dir)
                if not self.files:
                    raise BagError(f"not a bag: no {METADATA_FILE} and no .mcap files",
                                   self.dir)
        else:
            self.dir = self.path.parent
            self.files = [self.path]
        if check:
            for f in self.files:
                self._check_file(f)
        self._topics: dict[str, TopicMeta] | None = None

    @staticmethod
    def _check_file(path: Path) -> None:
        try:
            with open(path, "rb") as fh:
                head = fh.read(8)
        except OSError as exc:
            raise BagError(f"cannot open ({exc.strerror})", path) from None
        if head != b"\x89MCAP0\r\n":
            raise BagError("empty file" if not head else "not an MCAP file (bad magic)",
                           path, 0)
        if not has_footer(path):
            size = path.stat().st_size
            raise BagError(f"truncated or unfinished: no footer at the end of the file "
                           f"({size} bytes; {REINDEX_HINT})", path, size)

    # ----------------------------------------------------------------- topics

    @property
    def topics(self) -> dict[str, TopicMeta]:
        """Topics by name: from metadata.yaml, completed by the files' channels."""
        if self._topics is None:
            topics: dict[str, TopicMeta] = {}
            if self.metadata is not None:
                topics = {t.name: t for t in self.metadata.topics}
            complete = self.metadata is not None and not self._unlisted and all(
                t.type for t in topics.values())
            for f in [] if complete else self.files:
                summary = read_summary(f)
                if summary is None:
                    sc = McapScanner(f, strict=False)
                    for _ in sc.records():
                        pass
                    schemas, channels = sc.schemas, sc.channels
                else:
                    schemas, channels = summary.schemas, summary.channels
                for c in channels.values():
                    t = topic_from_channel(c, schemas)
                    old = topics.get(t.name)
                    if old is None:
                        topics[t.name] = t
                    else:
                        old.type = old.type or t.type
                        old.offered_qos_profiles = (old.offered_qos_profiles
                                                    or t.offered_qos_profiles)
                        old.type_description_hash = (old.type_description_hash
                                                     or t.type_description_hash)
            self._topics = topics
        return self._topics

    def file_meta(self) -> list[FileMeta]:
        if self.metadata is not None:
            return list(self.metadata.files)
        return [FileMeta(path=f.name) for f in self.files]

    # ----------------------------------------------------------------- messages

    def messages(self, topics: Iterable[str] | None = None, start_time: int | None = None,
                 end_time: int | None = None) -> Iterator[BagMessage]:
        """All messages (of ``topics``), file by file; BagError on a damaged file."""
        wanted = None if topics is None else set(topics)
        for f in self.files:
            sc = McapScanner(f, strict=True)
            channels: dict[int, tuple[str, str, str]] = {}
            for rec in sc.records():
                if isinstance(rec, Msg):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        c = sc.channels.get(rec.channel_id)
                        if c is None:
                            raise BagError(f"message on unknown channel {rec.channel_id}", f)
                        s = sc.schemas.get(c.schema_id)
                        ch = channels[rec.channel_id] = (
                            c.topic, s.name if s else "",
                            s.data.decode("utf-8", "replace") if s else "")
                    if wanted is not None and ch[0] not in wanted:
                        continue
                    if start_time is not None and rec.log_time < start_time:
                        continue
                    if end_time is not None and rec.log_time > end_time:
                        continue
                    yield BagMessage(ch[0], ch[1], rec.log_time, rec.publish_time,
                                     bytes(rec.data), f, ch[2])

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time: from metadata.yaml or the files' statistics, else None."""
        if self.metadata is not None and self.metadata.message_count:
            return self.metadata.starting_time, self.metadata.end_time
        lo, hi = None, None
        for f in self.files:
            s = read_summary(f)
            if s is None or s.statistics is None:
                return None
            if s.statistics.message_count:
                lo = s.statistics.message_start_time if lo is None else min(
                    lo, s.statistics.message_start_time)
                hi = s.statistics.message_end_time if hi is None else max(
                    hi, s.statistics.message_end_time)
        return None if lo is None else (lo, hi)
