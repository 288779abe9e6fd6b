"""Writing rosbag2 (Jazzy, MCAP storage) directories from already-serialized CDR messages.

::

    bag = BagWriter("out/run1", compression="zstd", max_bag_size=500 << 20)
    imu = bag.add_topic("/imu", "sensor_msgs/msg/Imu", offered_qos_profiles=[profile])
    bag.write(imu, cdr_bytes, log_time_ns)
    bag.close()                       # finishes the file, rewrites metadata.yaml

Layout: ``out/run1/metadata.yaml`` and ``out/run1/run1_0.mcap``, ``run1_1.mcap``, ... (a new
file when the current one reaches ``max_bag_size`` bytes or ``max_bag_duration`` seconds of
messages). Each file has profile ``ros2``, one ``ros2msg`` schema per type (the complete
definition with its dependencies) and one ``cdr`` channel per topic whose metadata carries
``offered_qos_profiles`` and ``topic_type_hash``, as rosbag2 writes them.

Crash safety: ``metadata.yaml`` is written when the bag is opened and every
``metadata_period`` seconds; the chunk being filled is written out when it reaches
``chunk_size`` bytes or is ``flush_period`` seconds old (call :meth:`tick` from a timer so this
also happens when no message arrives). A process killed at any moment therefore loses at
most the last ``flush_period`` seconds; ``bag_tool reindex`` makes the rest readable.

A failed write (a full disk: ``ENOSPC``) stops the bag instead: the file is cut back to the
end of the last chunk written whole and given an end (data end, footer, magic) so it reads
without repair, ``metadata.yaml`` is rewritten with the messages that file holds, and the
write, tick, flush or close that met the error raises one :class:`BagError` naming the bag
(every later call raises the same one). Messages of the chunk being filled are lost.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from creps_ros.bag import msgdefs
from creps_ros.bag.errors import BagError
from creps_ros.bag.mcapio import MAGIC, REINDEX_HINT
from creps_ros.bag.metadata import METADATA_FILE, BagMetadata, FileMeta, TopicMeta
from creps_ros.bag.qos import dump_profiles

LIBRARY = "creps_ros.bag"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE, "": CompressionType.NONE}


@dataclass
class _Topic:
    meta: TopicMeta
    definition: str
    channel_id: int | None = None      # in the current file


class _BagFile:
    """The output file of one ``.mcap``, unbuffered: a write reaches the OS whole or raises,
    so what is in the file is always known and can be cut back after an error."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            done += os.write(self._fd, view[done:])
        self._pos += done
        return done

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def truncate(self, size: int) -> None:
        os.ftruncate(self._fd, size)
        os.lseek(self._fd, size, os.SEEK_SET)
        self._pos = size

    @property
    def closed(self) -> bool:
        return self._fd < 0

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


def _file_end() -> bytes:
    """Data end, a footer without summary, the magic: a complete MCAP file's last bytes."""
    b = RecordBuilder()
    DataEnd(0).write(b)
    Footer(0, 0, 0).write(b)
    return bytes(b.end()) + MAGIC


@dataclass
class _File:
    path: Path
    fh: _BagFile
    writer: McapWriter
    meta: FileMeta
    first_time: int | None = None
    last_time: int = 0
    schema_ids: dict[str, int] = field(default_factory=dict)


def storage_file_name(bag_name: str, index: int) -> str:
    return f"{bag_name}_{index}.mcap"


class BagWriter:
    def __init__(self, bag_dir: str | Path, *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, max_bag_size: int = 0,
                 max_bag_duration: float = 0.0, flush_period: float = 1.0,
                 metadata_period: float = 5.0, custom_data: dict[str, str] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.dir = Path(bag_dir)
        if compression not in COMPRESSION:
            raise BagError(f"unknown compression {compression!r} (zstd, lz4 or none)")
        if self.dir.exists() and (not self.dir.is_dir() or any(self.dir.iterdir())):
            raise BagError("output already exists (choose a new directory)", self.dir)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create ({exc.strerror})", self.dir) from None
        self.name = self.dir.resolve().name
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(max_bag_duration * 1e9)
        self.flush_period = float(flush_period)
        self.metadata_period = float(metadata_period)
        self.custom_data = dict(custom_data or {})
        self._clock = clock
        self._lock = threading.RLock()
        self._topics: list[_Topic] = []
        self._by_name: dict[str, int] = {}
        self._files: list[FileMeta] = []
        self._file: _File | None = None
        self._start_wall_ns = time.time_ns()
        self._first_time: int | None = None
        self._last_time = 0
        self._count = 0
        self._last_flush = clock()
        self._last_meta = clock()
        self.closed = False
        #: the error that stopped the bag (a full disk), raised again by every later call
        self.error: BagError | None = None
        self._good_end = 0                  # the current file's end after its last whole chunk
        self._good: tuple = ()              # the counters at that point
        self._open_file()
        self.write_metadata()

    # ------------------------------------------------------------------ topics

    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: list[dict[str, Any]] | None = None,
                  type_hash: str | None = None, definition: str | None = None) -> int:
        """Register a topic (once); returns the handle for :meth:`write`. The definition and
        hash default to the installed interface files; a type that is not installed gets an
        empty definition."""
        with self._lock:
            if name in self._by_name:
                return self._by_name[name]
            type_name = msgdefs.normalize_type(type_name)
            if definition is None:
                try:
                    definition = msgdefs.full_definition(type_name)
                except (msgdefs.DefinitionNotFound, ValueError):
                    definition = ""
            meta = TopicMeta(name=name, type=type_name,
                             offered_qos_profiles=list(offered_qos_profiles or []),
                             type_description_hash=type_hash or msgdefs.type_hash(type_name))
            self._check_open()
            self._topics.append(_Topic(meta, definition))
            handle = len(self._topics) - 1
            self._by_name[name] = handle
            try:
                self._register(self._topics[handle])
            except OSError as exc:
                raise self._stop(exc) from None
            return handle

    def topic(self, name: str) -> int | None:
        return self._by_name.get(name)

    @property
    def topics(self) -> list[TopicMeta]:
        return [t.meta for t in self._topics]

    def _register(self, topic: _Topic) -> None:
        f = self._file
        assert f is not None
        sid = f.schema_ids.get(topic.meta.type)
        if sid is None:
            sid = f.writer.register_schema(topic.meta.type, "ros2msg",
                                           topic.definition.encode("utf-8"))
            f.schema_ids[topic.meta.type] = sid
        topic.channel_id = f.writer.register_channel(
            topic.meta.name, "cdr", sid,
            {"offered_qos_profiles": dump_profiles(topic.meta.offered_qos_profiles),
             "topic_type_hash": topic.meta.type_description_hash})

    # ------------------------------------------------------------------ files

    def _open_file(self) -> None:
        index = len(self._files)
        path = self.dir / storage_file_name(self.name, index)
        try:
            fh = _BagFile(path)  # closed in _close_file
        except OSError as exc:
            raise BagError(f"cannot create ({exc.strerror})", path) from None
        writer = McapWriter(fh, chunk_size=self.chunk_size,
                            compression=COMPRESSION[self.compression])
        writer.start(profile="ros2", library=LIBRARY)
        meta = FileMeta(path=path.name, starting_time=0, duration=0, message_count=0)
        self._files.append(meta)
        self._file = _File(path, fh, writer, meta)
        for t in self._topics:
            self._register(t)
        self._mark_good()

    def _close_file(self) -> None:
        f = self._file
        if f is None:
            return
        f.writer.add_metadata("rosbag2", {"serialized_metadata": self.metadata().info_yaml(),
                                          "ROS_DISTRO": "jazzy"})
        f.writer.finish()
        self._mark_good()
        f.fh.close()
        self._file = None

    def split(self) -> None:
        """Finish the current file and continue in the next one."""
        with self._lock:
            self._check_open()
            try:
                self._close_file()
                self._open_file()
                self.write_metadata()
            except OSError as exc:
                raise self._stop(exc) from None
            except BagError as exc:         # the next file could not be created
                raise self._stop(exc) from None

    # ------------------------------------------------------------------ write errors

    def _mark_good(self) -> None:
        """Everything written so far is whole in the file: remember where and how much."""
        f = self._file
        if f is None:
            return
        self._good_end = f.fh.tell()
        self._good = ([t.meta.message_count for t in self._topics],
                      (f.first_time, f.last_time, f.meta.message_count, f.meta.starting_time,
                       f.meta.duration),
                      self._count, self._first_time, self._last_time)

    def _restore_good(self) -> None:
        counts, file_state, self._count, self._first_time, self._last_time = self._good
        for i, t in enumerate(self._topics):
            t.meta.message_count = counts[i] if i < len(counts) else 0
        f = self._file
        if f is not None:
            (f.first_time, f.last_time, f.meta.message_count, f.meta.starting_time,
             f.meta.duration) = file_state

    def _check_open(self) -> None:
        if self.error is not None:
            raise self.error
        if self.closed:
            raise BagError("bag is closed", self.dir)

    def _save_metadata_after_error(self) -> bool:
        """metadata.yaml for what the files hold: atomically if there is room, else over the
        old one in place when the new text fits in the blocks it has (none to allocate)."""
        text = self.metadata().to_yaml().encode("utf-8")
        try:
            self.metadata().save(self.dir)
            return True
        except OSError:
            pass
        path = self.dir / METADATA_FILE
        try:
            st = path.stat()
            if len(text) > max(st.st_size, st.st_blocks * 512):
                return False
            with open(path, "r+b") as fh:
                fh.write(text)
                fh.truncate()
                fh.flush()
                os.fsync(fh.fileno())
            return True
        except OSError:
            return False

    def _stop(self, exc: OSError | BagError) -> BagError:
        """Stop the bag after a failed write: cut the file back to its last whole chunk and
        end it, rewrite the metadata for that, close; the error to raise (one line)."""
        if self.error is not None:
            return self.error
        f = self._file
        self._restore_good()
        self._file = None
        self.closed = True
        ended = f is None
        if f is not None and not f.fh.closed:
            try:
                f.fh.truncate(self._good_end)   # frees the space the partial chunk took
                f.fh.write(_file_end())
                ended = True
            except OSError:
                try:
                    f.fh.truncate(self._good_end)
                except OSError:
                    pass
            f.fh.close()
        meta_ok = self._save_metadata_after_error()
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        where = f" while writing {f.path.name}" if f is not None else ""
        kept = (f"{self._count} messages on {len(self._topics)} topics kept" +
                (", listed in metadata.yaml" if meta_ok else
                 f", metadata.yaml not updated ({REINDEX_HINT})"))
        if not ended:
            kept += f"; the last file has no end ({REINDEX_HINT})"
        self.error = BagError(f"{reason}{where}: recording stopped; {kept}", self.dir)
        return self.error

    # ------------------------------------------------------------------ messages

    def write(self, handle: int, data: bytes, log_time: int,
              publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message (CDR bytes as received) at ``log_time`` [ns]."""
        with self._lock:
            self._check_open()
            f = self._file
            assert f is not None
            if (self.max_bag_duration_ns and f.first_time is not None
                    and log_time - f.first_time >= self.max_bag_duration_ns):
                self.split()
                f = self._file
                assert f is not None
            topic = self._topics[handle]
            end = f.fh.tell()
            try:
                f.writer.add_message(topic.channel_id, log_time, data,
                                     log_time if publish_time is None else publish_time,
                                     sequence & 0xFFFFFFFF)
            except OSError as exc:
                raise self._stop(exc) from None
            topic.meta.message_count += 1
            self._count += 1
            if f.first_time is None:
                f.first_time = log_time
            f.first_time = min(f.first_time, log_time)
            f.last_time = max(f.last_time, log_time)
            f.meta.message_count += 1
            f.meta.starting_time = f.first_time
            f.meta.duration = f.last_time - f.first_time
            if self._first_time is None:
                self._first_time = log_time
            self._first_time = min(self._first_time, log_time)
            self._last_time = max(self._last_time, log_time)
            if f.fh.tell() != end:          # a chunk (this message its last) went out whole
                self._mark_good()
            if self.max_bag_size and f.fh.tell() >= self.max_bag_size:
                self.split()
            else:
                self.tick()

    def flush(self) -> None:
        """Write the open chunk out to the file now (to the OS, not fsync'ed)."""
        with self._lock:
            if not self.closed and self._file is not None:
                try:
                    self._file.writer.flush()
                except OSError as exc:
                    raise self._stop(exc) from None
                self._mark_good()
                self._last_flush = self._clock()

    def tick(self) -> None:
        """Time-based work: write out a chunk older than ``flush_period`` and refresh
        ``metadata.yaml`` every ``metadata_period``. Cheap when nothing is due."""
        with self._lock:
            if self.error is not None:
                raise self.error
            if self.closed or self._file is None:
                return
            now = self._clock()
            if now - self._last_flush >= self.flush_period:
                self.flush()
            if now - self._last_meta >= self.metadata_period:
                self.write_metadata()

    # ------------------------------------------------------------------ metadata

    @property
    def message_count(self) -> int:
        return self._count

    def metadata(self) -> BagMetadata:
        start = self._first_time if self._first_time is not None else self._start_wall_ns
        return BagMetadata(
            files=[FileMeta(f.path, f.starting_time or start, f.duration, f.message_count)
                   for f in self._files],
            topics=[TopicMeta(**vars(t.meta)) for t in self._topics],
            starting_time=start,
            duration=(self._last_time - start) if self._first_time is not None else 0,
            message_count=self._count, custom_data=self.custom_data or None)

    def write_metadata(self) -> None:
        with self._lock:
            try:
                self.metadata().save(self.dir)
            except OSError as exc:
                raise self._stop(exc) from None
            self._last_meta = self._clock()

    def close(self) -> BagMetadata:
        """Finish the current file and write the final ``metadata.yaml`` (idempotent). After
        a write error the bag is already closed: returns what it holds, without raising."""
        with self._lock:
            if not self.closed:
                try:
                    self._close_file()
                except OSError as exc:
                    raise self._stop(exc) from None
                self.closed = True
                self.write_metadata()
            return self.metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
