"""Reading MCAP files record by record, knowing where every record starts.

The :mod:`mcap` package's readers either need the summary (seeking reader) or stop with a
bare exception at the first bad byte (stream reader). Here the file is walked record by
record so that every problem is reported with the file name and the byte offset, and so that
recovery can keep everything before the damage:

* ``strict=True`` (reading, replay): a truncated, unfinished or corrupt file raises
  :class:`~creps_ros.bag.errors.BagError` naming the offset;
* ``strict=False`` (recovery): the walk stops at the first framing problem (a record cut
  short, an impossible length, an unknown opcode) and skips a chunk whose contents fail to
  decompress or to match their CRC; what happened is in :attr:`McapScanner.problems`.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, ChunkIndex, Metadata, Schema, Statistics

from creps_ros.bag.errors import BagError

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 1 + 8 + 20        # opcode, length, summary_start, summary_offset_start, crc

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, \
    0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, \
    0x0D, 0x0E, 0x0F
OPCODE_NAMES = {
    OP_HEADER: "header", OP_FOOTER: "footer", OP_SCHEMA: "schema", OP_CHANNEL: "channel",
    OP_MESSAGE: "message", OP_CHUNK: "chunk", OP_MESSAGE_INDEX: "message index",
    OP_CHUNK_INDEX: "chunk index", OP_ATTACHMENT: "attachment",
    OP_ATTACHMENT_INDEX: "attachment index", OP_STATISTICS: "statistics",
    OP_METADATA: "metadata", OP_METADATA_INDEX: "metadata index",
    OP_SUMMARY_OFFSET: "summary offset", OP_DATA_END: "data end"}
_MSG_HEAD = struct.Struct("<HIQQ")
_REC_HEAD = struct.Struct("<BQ")
REINDEX_HINT = "run 'bag_tool reindex' on the bag directory to recover it"


class Msg(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(body))


def _parse_schema(body: bytes) -> Schema:
    return Schema.read(_stream(body))


def _parse_channel(body: bytes) -> Channel:
    return Channel.read(_stream(body))


def _parse_message(body: bytes) -> Msg:
    if len(body) < _MSG_HEAD.size:
        raise ValueError(f"message record of {len(body)} bytes is shorter than its header")
    cid, seq, log_time, pub_time = _MSG_HEAD.unpack_from(body, 0)
    return Msg(cid, seq, log_time, pub_time, bytes(body[_MSG_HEAD.size:]))


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


@dataclass
class Summary:
    """What a finished file's summary section says (None pieces if absent)."""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)


def has_footer(path: Path) -> bool:
    """Whether the file ends with a footer record and the magic (i.e. it was finished)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            if size < 8 + 8 + FOOTER_SIZE:
                return False
            fh.seek(size - 8 - FOOTER_SIZE)
            tail = fh.read(8 + FOOTER_SIZE)
    except OSError:
        return False
    op, length = _REC_HEAD.unpack_from(tail, 0)
    return tail[-8:] == MAGIC and op == OP_FOOTER and length == 20


def read_summary(path: Path) -> Summary | None:
    """Schemas, channels, statistics and chunk indexes from the summary section, or None
    when the file has no footer or no summary (then scan it)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            if not has_footer(path):
                return None
            fh.seek(size - 8 - FOOTER_SIZE + 9)
            summary_start, _ = struct.unpack("<QQ", fh.read(16))
            footer_at = size - 8 - FOOTER_SIZE
            if summary_start == 0 or not 8 <= summary_start <= footer_at:
                return None
            fh.seek(summary_start)
            data = fh.read(footer_at - summary_start)
    except OSError:
        return None
    out = Summary()
    pos = 0
    try:
        while pos + 9 <= len(data):
            op, length = _REC_HEAD.unpack_from(data, pos)
            body = data[pos + 9: pos + 9 + length]
            if len(body) != length:
                return None
            if op == OP_SCHEMA:
                s = _parse_schema(body)
                out.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = _parse_channel(body)
                out.channels[c.id] = c
            elif op == OP_STATISTICS:
                out.statistics = Statistics.read(_stream(body))
            elif op == OP_CHUNK_INDEX:
                out.chunk_indexes.append(ChunkIndex.read(_stream(body)))
            pos += 9 + length
    except Exception:  # any parse failure: treat as "no usable summary"
        return None
    return out


class McapScanner:
    """One pass over a file's records: schemas, channels, messages, metadata, attachments.

    Iterate :meth:`records`; afterwards :attr:`complete` says whether the footer was
    reached, :attr:`valid_end` is the offset after the last good record of the data section
    and :attr:`problems` lists (offset, reason) of everything skipped or stopped at.
    """

    def __init__(self, path: str | Path, strict: bool = True, validate_crc: bool = True,
                 sort_chunks: bool = True) -> None:
        self.path = Path(path)
        self.strict = strict
        self.validate_crc = validate_crc
        self.sort_chunks = sort_chunks
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.profile = ""
        self.library = ""
        self.complete = False
        self.valid_end = 0
        self.problems: list[tuple[int, str]] = []
        self.chunks = 0
        self.size = 0

    # ----------------------------------------------------------------- errors

    def _fail(self, offset: int, reason: str) -> None:
        """Strict: raise. Lenient: note it (the caller decides whether to go on)."""
        if self.strict:
            raise BagError(reason, self.path, offset)
        self.problems.append((offset, reason))

    # ----------------------------------------------------------------- walk

    def records(self) -> Iterator[Schema | Channel | Msg | Metadata | Attachment]:
        try:
            fh = open(self.path, "rb")  # closed in finally below
        except OSError as exc:
            raise BagError(f"cannot open ({exc.strerror})", self.path) from None
        try:
            yield from self._walk(fh)
        finally:
            fh.close()

    def _walk(self, fh) -> Iterator:
        fh.seek(0, 2)
        self.size = size = fh.tell()
        fh.seek(0)
        magic = fh.read(8)
        if magic != MAGIC:
            what = "empty file" if size == 0 else "not an MCAP file (bad magic)"
            raise BagError(what, self.path, 0)
        offset = 8
        in_data = True
        first = True
        while True:
            head = fh.read(9)
            if len(head) < 9:
                if len(head) == 0:
                    self._fail(offset, "truncated: the file ends without a footer (the writer "
                               f"did not finish; {REINDEX_HINT})")
                else:
                    self._fail(offset, "truncated: the file ends inside a record header "
                               f"({REINDEX_HINT})")
                return
            op, length = _REC_HEAD.unpack(head)
            name = OPCODE_NAMES.get(op)
            if name is None and op < 0x80:
                self._fail(offset, f"corrupt: unknown record opcode 0x{op:02x}")
                return
            if length > size - offset - 9:
                self._fail(offset, f"truncated: {name or 'a'} record claims {length} bytes, "
                           f"only {size - offset - 9} remain ({REINDEX_HINT})")
                return
            if first and op != OP_HEADER:
                self._fail(offset, "corrupt: the first record is not a header")
                return
            body = fh.read(length)
            if op == OP_FOOTER:
                tail = fh.read(8)
                if tail != MAGIC:
                    self._fail(offset + 9 + length, "corrupt: the footer is not followed by "
                               "the MCAP end magic")
                    return
                self.complete = True
                if in_data:
                    self.valid_end = offset
                return
            try:
                yield from self._record(op, body, offset, in_data)
            except BagError:
                raise
            except _Skip:
                pass
            except Exception as exc:  # any parse error is corruption here
                self._fail(offset, f"corrupt {name} record ({type(exc).__name__}: {exc})")
                return
            first = False
            offset += 9 + length
            if op == OP_DATA_END:
                in_data = False
            if in_data:
                self.valid_end = offset

    def _record(self, op: int, body: bytes, offset: int, in_data: bool) -> Iterator:
        if op == OP_HEADER:
            s = _stream(body)
            self.profile = s.read_prefixed_string()
            self.library = s.read_prefixed_string()
        elif op == OP_SCHEMA:
            yield from self._schema(_parse_schema(body))
        elif op == OP_CHANNEL:
            yield from self._channel(_parse_channel(body))
        elif op == OP_MESSAGE:
            if in_data:
                yield _parse_message(body)
        elif op == OP_CHUNK:
            if in_data:
                yield from self._chunk(body, offset)
        elif op == OP_METADATA and in_data:
            yield Metadata.read(_stream(body))
        elif op == OP_ATTACHMENT and in_data:
            yield Attachment.read(_stream(body))

    def _schema(self, s: Schema) -> Iterator:
        if s.id not in self.schemas:
            self.schemas[s.id] = s
            yield s

    def _channel(self, c: Channel) -> Iterator:
        if c.id not in self.channels:
            self.channels[c.id] = c
            yield c

    def _chunk(self, body: bytes, offset: int) -> Iterator:
        try:
            start, end, usize, crc = struct.unpack_from("<QQQI", body, 0)
            (clen,) = struct.unpack_from("<I", body, 28)
            compression = bytes(body[32:32 + clen]).decode("utf-8")
            (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
            data = body[40 + clen: 40 + clen + dlen]
            if len(data) != dlen:
                raise ValueError("compressed data overruns the record")
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            self._fail(offset, f"corrupt chunk header ({exc})")
            raise _Skip from None
        try:
            buf = decompress(compression, bytes(data), usize)
        except Exception as exc:  # zstd/lz4 raise their own types
            self._fail(offset, f"corrupt chunk: {compression or 'raw'} data does not "
                       f"decompress ({type(exc).__name__}: {exc})")
            raise _Skip from None
        if len(buf) != usize:
            self._fail(offset, f"corrupt chunk: {len(buf)} bytes after decompression, header "
                       f"says {usize}")
            raise _Skip from None
        if self.validate_crc and crc != 0 and zlib.crc32(buf) != crc:
            self._fail(offset, "corrupt chunk: CRC mismatch")
            raise _Skip from None
        self.chunks += 1
        out: list = []
        msgs: list[Msg] = []
        pos = 0
        n = len(buf)
        try:
            while pos < n:
                op, length = _REC_HEAD.unpack_from(buf, pos)
                end_rec = pos + 9 + length
                if end_rec > n:
                    raise ValueError(f"inner record at +{pos} overruns the chunk")
                if op == OP_MESSAGE:
                    if length < _MSG_HEAD.size:
                        raise ValueError(f"inner message at +{pos} is too short")
                    cid, seq, lt, pt = _MSG_HEAD.unpack_from(buf, pos + 9)
                    msgs.append(Msg(cid, seq, lt, pt, buf[pos + 9 + _MSG_HEAD.size: end_rec]))
                elif op == OP_SCHEMA:
                    out.extend(self._schema(_parse_schema(buf[pos + 9: end_rec])))
                elif op == OP_CHANNEL:
                    out.extend(self._channel(_parse_channel(buf[pos + 9: end_rec])))
                pos = end_rec
        except Exception as exc:
            self._fail(offset, f"corrupt chunk contents ({exc})")
            raise _Skip from None
        if self.sort_chunks:
            msgs.sort(key=lambda m: m.log_time)
        yield from out
        yield from msgs


class _Skip(Exception):
    """A chunk that could not be used (already noted in problems, lenient mode)."""
