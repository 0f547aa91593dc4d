"""An MCAP writer with a bulk message path: ``mcap.writer.Writer``'s bytes, at numpy speed.

``mcap.writer.Writer.add_message`` costs about 3 µs per message in Python, which made it
the recorder's ceiling (75 k samples/s of four topics). :class:`ChunkedWriter` takes the
Message records of a whole block at once (laid out by the numba kernels of
:mod:`._write_kernels`) and does per chunk what the library does per message: it closes a
chunk where the library would (:func:`._write_kernels.chunk_ends`), compresses it with
the library's zstd call (``zstandard.compress``, level 3) on worker threads
(zstandard and zlib release the GIL), and writes the Chunk, its Message Index records,
and at the end the Data End record and the summary (schemas, channels, statistics,
chunk, attachment and metadata indexes, summary offsets) exactly as the library does,
with data, chunk and summary CRCs. At the library's compression level (``level=3``, what
``zstandard.compress`` uses) the file is byte for byte the one ``Writer(chunk_size,
CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)`` writes for the same
calls; tests/test_record_writer.py holds it to that.
"""

from __future__ import annotations

import struct
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from confaudit.logs._crc import crc32
from confaudit.logs._write_kernels import (
    I64Array,
    U8Array,
    U64Array,
    chunk_ends,
    message_indexes,
)

MAGIC = b"\x89MCAP0\r\n"
#: Blocks of chunks compressed ahead of the one being written (bounds their memory).
_AHEAD = 2
_CHUNK_HEAD = struct.Struct("<BQQQQI")
#: ``zstandard.compress``'s default level, the one ``mcap.writer.Writer`` uses.
LIBRARY_LEVEL = 3


@dataclass(frozen=True, eq=False)
class MessageBlock:
    """Message records laid end to end, and per message its size, channel and log time."""

    records: U8Array
    sizes: I64Array
    channels: I64Array
    log_times: U64Array


@dataclass(frozen=True, eq=False)
class _Closed:
    """A closed chunk before compression: its records and what its index entries need."""

    data: bytes
    start_time: int
    end_time: int
    parts: list[tuple[I64Array, U64Array, I64Array]]


@dataclass(frozen=True, eq=False)
class _Ready:
    """A chunk compressed: the bytes, the CRC of the records, its Message Index records."""

    compressed: bytes
    crc: int
    index: list[tuple[int, bytes]]


def _record(write: object) -> bytes:
    builder = RecordBuilder()
    write(builder)  # type: ignore[operator]
    return bytes(builder.end())  # type: ignore[no-untyped-call]


class ChunkedWriter:
    """Writes one MCAP file to ``stream`` (zstd chunks of at most ``chunk_size`` bytes
    before their last message, compressed at ``level`` by ``workers`` threads, every
    index, every CRC); call :meth:`finish` to complete it, and :meth:`close` in any case
    (it stops the compression threads)."""

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_size: int,
        profile: str = "",
        library: str = "",
        workers: int = 2,
        level: int = LIBRARY_LEVEL,
    ) -> None:
        self._out = stream
        try:
            self._pos = stream.tell()
        except (OSError, AttributeError):
            self._pos = 0
        self._crc = 0
        self._chunk_size = chunk_size
        self._level = level
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers))
        self._local = threading.local()
        self._jobs: deque[tuple[list[_Closed], Future[list[_Ready]]]] = deque()
        self._closed: list[_Closed] = []
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._counts: dict[int, int] = {}
        self._messages = 0
        self._start_time = self._end_time = 0
        self._chunks: list[ChunkIndex] = []
        self._attachments: list[AttachmentIndex] = []
        self._metadata: list[MetadataIndex] = []
        self._pieces: list[bytes | memoryview] = []
        self._index_parts: list[tuple[I64Array, U64Array, I64Array]] = []
        self._count = self._chunk_msgs = 0
        self._chunk_start = self._chunk_end = 0
        self._write(MAGIC)
        self._write(_record(Header(profile=profile, library=library).write))

    # -- records outside messages ----------------------------------------------------------

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._append(_record(schema.write))
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._append(_record(channel.write))
        return channel.id

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        self._drain(0)
        att = Attachment(
            create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
        )
        raw = _record(att.write)
        self._attachments.append(
            AttachmentIndex(
                offset=self._pos,
                length=len(raw),
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._write(raw)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._drain(0)
        raw = _record(Metadata(name=name, metadata=data).write)
        self._metadata.append(MetadataIndex(offset=self._pos, length=len(raw), name=name))
        self._write(raw)

    # -- messages ----------------------------------------------------------------------------

    def add_messages(self, block: MessageBlock) -> None:
        """Append the messages of ``block`` in order, closing chunks where the library would."""
        n = block.sizes.shape[0]
        if n == 0:
            return
        self._statistics(block)
        starts = np.zeros(n + 1, np.int64)
        np.cumsum(block.sizes, out=starts[1:])
        ends = chunk_ends(block.sizes, self._count, self._chunk_size)
        a = 0
        for e in ends[:-1].tolist():
            self._segment(block, starts, a, e + 1)
            self._close_chunk()
            a = e + 1
        if a < n:
            self._segment(block, starts, a, n)
        self._submit()

    def _statistics(self, block: MessageBlock) -> None:
        lo, hi = int(block.log_times.min()), int(block.log_times.max())
        self._start_time = lo if self._messages == 0 else min(lo, self._start_time)
        self._end_time = max(hi, self._end_time)
        self._messages += int(block.sizes.shape[0])
        counts = np.bincount(block.channels)
        ids = np.flatnonzero(counts)
        # channels in the order of their first message (the library's dict order)
        first = [int(np.argmax(block.channels == c)) for c in ids.tolist()]
        for j in np.argsort(first, kind="stable").tolist():
            cid = int(ids[j])
            self._counts[cid] = self._counts.get(cid, 0) + int(counts[cid])

    def _segment(self, block: MessageBlock, starts: I64Array, a: int, b: int) -> None:
        lo, hi = int(starts[a]), int(starts[b])
        times = block.log_times[a:b]
        t_lo, t_hi = int(times.min()), int(times.max())
        self._chunk_start = t_lo if self._chunk_msgs == 0 else min(t_lo, self._chunk_start)
        self._chunk_end = max(t_hi, self._chunk_end)
        self._index_parts.append((block.channels[a:b], times, starts[a:b] - lo + self._count))
        self._pieces.append(memoryview(block.records.data)[lo:hi])
        self._count += hi - lo
        self._chunk_msgs += b - a

    # -- chunks ------------------------------------------------------------------------------

    def _open_chunk(self) -> None:
        self._pieces = []
        self._index_parts = []
        self._count = 0
        self._chunk_msgs = 0
        self._chunk_start = self._chunk_end = 0

    def _append(self, raw: bytes) -> None:
        """A schema or channel record goes into the open chunk, as with the library."""
        self._pieces.append(raw)
        self._count += len(raw)

    def _close_chunk(self) -> None:
        if self._chunk_msgs == 0:
            return
        self._closed.append(
            _Closed(b"".join(self._pieces), self._chunk_start, self._chunk_end, self._index_parts)
        )
        self._open_chunk()

    def _submit(self) -> None:
        """Compress the chunks closed so far as one job (one GIL hand-over per block)."""
        if self._closed:
            batch, self._closed = self._closed, []
            self._jobs.append((batch, self._pool.submit(self._compress, batch)))
        self._drain(_AHEAD)

    def _compress(self, batch: list[_Closed]) -> list[_Ready]:
        comp = getattr(self._local, "zstd", None)
        if comp is None:
            comp = self._local.zstd = zstandard.ZstdCompressor(level=self._level)
        return [
            _Ready(comp.compress(c.data), crc32(c.data), _message_indexes(c.parts)) for c in batch
        ]

    def _drain(self, keep: int) -> None:
        """Write the compressed chunks, oldest first, until ``keep`` jobs are left in flight."""
        while len(self._jobs) > keep:
            batch, job = self._jobs.popleft()
            for closed, ready in zip(batch, job.result(), strict=True):
                self._write_chunk(closed, ready)

    def _write_chunk(self, c: _Closed, r: _Ready) -> None:
        start = self._pos
        length = 8 + 8 + 8 + 4 + 4 + 4 + 8 + len(r.compressed)
        size = len(c.data)
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, length, c.start_time, c.end_time, size, r.crc)
        self._write(head + b"\x04\x00\x00\x00zstd" + struct.pack("<Q", len(r.compressed)))
        self._write(r.compressed)
        index_start = self._pos
        offsets: dict[int, int] = {}
        for cid, raw in r.index:
            offsets[cid] = self._pos
            self._write(raw)
        self._chunks.append(
            ChunkIndex(
                message_start_time=c.start_time,
                message_end_time=c.end_time,
                chunk_start_offset=start,
                chunk_length=9 + length,
                message_index_offsets=offsets,
                message_index_length=self._pos - index_start,
                compression="zstd",
                compressed_size=len(r.compressed),
                uncompressed_size=size,
            )
        )

    def _write(self, data: bytes | memoryview) -> None:
        self._out.write(data)
        self._crc = crc32(data, self._crc)
        self._pos += len(data)

    # -- end -------------------------------------------------------------------------------

    def finish(self) -> None:
        """Close the last chunk, write Data End, the summary, the footer and the magic."""
        self._close_chunk()
        self._submit()
        self._drain(0)
        self._write(_record(DataEnd(data_section_crc=self._crc).write))
        summary_start = self._pos
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[object]) -> None:
            begin = builder.count
            for r in records:
                r.write(builder)  # type: ignore[attr-defined]
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + begin,
                    group_length=builder.count - begin,
                )
            )

        stats = Statistics(
            message_count=self._messages,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachments),
            metadata_count=len(self._metadata),
            chunk_count=len(self._chunks),
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            channel_message_counts=self._counts,
        )
        group(Opcode.SCHEMA, list(self._schemas))
        group(Opcode.CHANNEL, list(self._channels))
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, list(self._chunks))
        group(Opcode.ATTACHMENT_INDEX, list(self._attachments))
        group(Opcode.METADATA_INDEX, list(self._metadata))
        offset_start = summary_start + builder.count
        for o in offsets:
            o.write(builder)
        summary = bytes(builder.end())  # type: ignore[no-untyped-call]
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start)
        crc = crc32(footer_head, crc32(summary))
        self._out.write(summary)
        self._out.write(
            _record(
                Footer(
                    summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc
                ).write
            )
        )
        self._out.write(MAGIC)
        self.close()

    def close(self) -> None:
        """Stop the compression threads (pending chunks are dropped)."""
        for _, job in self._jobs:
            job.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)


def _message_indexes(parts: list[tuple[I64Array, U64Array, I64Array]]) -> list[tuple[int, bytes]]:
    """The Message Index records of one chunk, channels in order of their first message."""
    channels = np.concatenate([p[0] for p in parts])
    times = np.concatenate([p[1] for p in parts])
    offsets = np.concatenate([p[2] for p in parts])
    out = np.empty(15 * channels.shape[0] + 16 * channels.shape[0], np.uint8)
    ids, ends = message_indexes(channels, times, offsets, out)
    raw = out.tobytes()
    starts = [0, *ends.tolist()]
    return [(cid, raw[a:b]) for cid, a, b in zip(ids.tolist(), starts, starts[1:], strict=False)]
