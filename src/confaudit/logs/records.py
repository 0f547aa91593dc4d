"""Bounds-checked parsers for the MCAP record bodies the reader needs.

Every field is read through :class:`Cursor`, which raises :class:`BadRecord` (and only
that) when a length runs past the record, so a damaged file can never raise anything
else from here. Layouts follow the MCAP specification, section "Records".
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from confaudit.logs._crc import crc32

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

#: Records that belong to the summary section; met in the data section they end it.
SUMMARY_OPS = frozenset(
    {
        OP_FOOTER,
        OP_CHUNK_INDEX,
        OP_ATTACHMENT_INDEX,
        OP_STATISTICS,
        OP_METADATA_INDEX,
        OP_SUMMARY_OFFSET,
    }
)
#: Records that may follow Data End (the summary section, or the footer).
AFTER_DATA_END = SUMMARY_OPS | {OP_SCHEMA, OP_CHANNEL}
#: Footer record: opcode, length 20, summary_start u64, summary_offset_start u64, crc u32.
FOOTER_SIZE = 1 + 8 + 20

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
#: A Chunk Index record's start: start and end time, chunk offset and length, map size.
_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")
#: One entry of its message index offsets map: channel id, offset.
_CHANNEL_OFFSET = struct.Struct("<HQ")


class BadRecord(Exception):
    """A record body is inconsistent with its length (internal; never escapes the reader)."""


class Cursor:
    """Little-endian reads from ``buf[pos:end]`` that never run past ``end``."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise BadRecord
        self.pos = p + n
        return p

    def u16(self) -> int:
        return int(_U16.unpack_from(self.buf, self._take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack_from(self.buf, self._take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack_from(self.buf, self._take(8))[0])

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return self.buf[p : p + n]

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise BadRecord from exc

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        stop = self._take(size) + size
        inner = Cursor(self.buf, stop - size, stop)
        out: dict[str, str] = {}
        while inner.pos < stop:
            key = inner.string()
            out[key] = inner.string()
        return out


@dataclass(frozen=True)
class SchemaRecord:
    """A Schema record (id 0 is reserved for "no schema")."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    """A Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str]


@dataclass(frozen=True)
class ChunkHeader:
    """The fixed fields of a Chunk record and where its compressed records lie."""

    offset: int
    start_time: int
    end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records_start: int
    records_end: int


@dataclass(frozen=True)
class ChunkIndexRecord:
    """A Chunk Index record of the summary (trusted only when the summary CRC holds)."""

    start_time: int
    end_time: int
    offset: int
    length: int
    channels: frozenset[int]


@dataclass(frozen=True)
class AttachmentRecord:
    """An Attachment whose CRC (when present) was verified."""

    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class FooterRecord:
    """The Footer and the byte offset where it starts."""

    offset: int
    summary_start: int
    summary_offset_start: int
    summary_crc: int


#: Asked whether bytes after a record's known fields are padding (True) or damage.
TailCheck = Callable[[], bool]


def _tail(c: Cursor, tail_ok: TailCheck | None) -> None:
    # A record may carry bytes after the fields this reader knows (MCAP specification,
    # "Records": future fields are appended, readers skip them by the record length).
    # Outside CRC-checked chunks the caller can still tell such padding from a hit
    # length field: ``tail_ok`` says whether a record can start where this one ends.
    if tail_ok is not None and c.pos != c.end and not tail_ok():
        raise BadRecord


def read_schema(
    buf: bytes, pos: int, end: int, *, tail_ok: TailCheck | None = None
) -> SchemaRecord:
    c = Cursor(buf, pos, end)
    sid = c.u16()
    name = c.string()
    encoding = c.string()
    data = c.raw(c.u32())
    _tail(c, tail_ok)
    return SchemaRecord(sid, name, encoding, data)


def read_channel(
    buf: bytes, pos: int, end: int, *, tail_ok: TailCheck | None = None
) -> ChannelRecord:
    c = Cursor(buf, pos, end)
    cid = c.u16()
    schema_id = c.u16()
    topic = c.string()
    encoding = c.string()
    meta = c.string_map()
    _tail(c, tail_ok)
    return ChannelRecord(cid, schema_id, topic, encoding, meta)


def check_message_index(
    buf: bytes, pos: int, end: int, *, tail_ok: TailCheck | None = None
) -> None:
    """Raise BadRecord unless the body opens with ``channel u16, n u32, n/16 (time, offset)
    pairs`` (bytes after them: see :func:`_tail`)."""
    c = Cursor(buf, pos, end)
    c.u16()
    n = c.u32()
    c._take(n)  # within the record (the entries themselves are not needed)
    if n % 16:
        raise BadRecord
    _tail(c, tail_ok)


def read_chunk_header(buf: bytes, record: int, end: int) -> ChunkHeader:
    c = Cursor(buf, record + 9, end)
    start_time = c.u64()
    end_time = c.u64()
    usize = c.u64()
    crc = c.u32()
    size = c.u32()
    if size > 16:  # compression names are short ("", "lz4", "zstd")
        raise BadRecord
    try:
        compression = c.raw(size).decode("ascii")
    except UnicodeDecodeError as exc:
        raise BadRecord from exc
    n = c.u64()
    start = c._take(n)
    return ChunkHeader(record, start_time, end_time, usize, crc, compression, start, start + n)


def read_chunk_index(buf: bytes, pos: int, end: int) -> ChunkIndexRecord:
    # one unpack for the fixed fields and one pass over the map, not a Cursor read per
    # field: a summary holds a Chunk Index per chunk (81,000 in a 10^8-sample log), and
    # the walk reads all of them before the first rows
    head = _CHUNK_INDEX_HEAD.size
    if pos < 0 or end - pos < head:
        raise BadRecord
    start_time, end_time, offset, length, size = _CHUNK_INDEX_HEAD.unpack_from(buf, pos)
    p = pos + head
    if size % 10 or size > end - p:
        raise BadRecord
    channels = frozenset(ch for ch, _ in _CHANNEL_OFFSET.iter_unpack(buf[p : p + size]))
    return ChunkIndexRecord(start_time, end_time, offset, length, channels)


def read_attachment(buf: bytes, pos: int, end: int) -> tuple[AttachmentRecord, bool]:
    """Return the attachment and whether its CRC (if nonzero) matches."""
    c = Cursor(buf, pos, end)
    c.u64()  # log_time
    c.u64()  # create_time
    name = c.string()
    media_type = c.string()
    data = c.raw(c.u64())
    crc_end = c.pos
    crc = c.u32()
    ok = crc == 0 or crc32(memoryview(buf)[pos:crc_end]) == crc
    return AttachmentRecord(name, media_type, data), ok


def read_metadata(
    buf: bytes, pos: int, end: int, *, tail_ok: TailCheck | None = None
) -> tuple[str, dict[str, str]]:
    c = Cursor(buf, pos, end)
    name = c.string()
    meta = c.string_map()
    _tail(c, tail_ok)
    return name, meta


def read_u32(buf: bytes, pos: int, end: int) -> int:
    return Cursor(buf, pos, end).u32()


def read_record_offset(buf: bytes, pos: int, end: int) -> int:
    """The ``offset`` field that opens Attachment Index and Metadata Index records."""
    return Cursor(buf, pos, end).u64()


def read_footer(buf: bytes) -> FooterRecord | None:
    """The footer, if the file ends with ``footer record + magic``."""
    n = len(buf)
    pos = n - len(MAGIC) - FOOTER_SIZE
    if pos < len(MAGIC) or buf[n - len(MAGIC) :] != MAGIC:
        return None
    if buf[pos] != OP_FOOTER or _U64.unpack_from(buf, pos + 1)[0] != 20:
        return None
    c = Cursor(buf, pos + 9, pos + FOOTER_SIZE)
    return FooterRecord(pos, c.u64(), c.u64(), c.u32())


def record_header(buf: bytes, pos: int) -> tuple[int, int]:
    """``(opcode, length)`` of the record at ``pos`` (caller checks 9 bytes remain)."""
    return buf[pos], int(_U64.unpack_from(buf, pos + 1)[0])
