"""Read an MCAP file in file order and recover every intact chunk, damaged or not.

The data section is walked record by record from the magic. A chunk is used only if
its header is consistent, it decompresses to exactly its declared size, its CRC (when
the writer stored one) matches and its records frame exactly; any other chunk is
counted lost and skipped. When a record cannot be framed (a length or opcode was hit),
the walk re-synchronises on the next chunk that validates completely: the summary's
chunk index gives the candidates when the summary's CRC holds, otherwise the bytes are
searched for chunk headers. The summary, when intact, also gives the total number of
chunks, the schemas and channels of lost chunks, and the attachments and metadata that
the walk may have skipped. Nothing is ever executed or unpickled.

:func:`scan_file` keeps every recovered chunk (:attr:`Scan.blocks`); :func:`scan_stream`
hands each one to a sink as soon as it is recovered, in file order, and keeps none, so a
file of any size is walked in bounded memory (a memory map whose pages are given back
behind the walk). At most :data:`AHEAD` chunks are decompressed ahead of the one being
handed on, in both modes; the data-section CRC is taken beside the walk, range by range.
"""

from __future__ import annotations

import mmap
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from confaudit.errors import LogError
from confaudit.logs import records as rec
from confaudit.logs._crc import crc32
from confaudit.logs.chunks import Prepared, chunk_candidates, prepare_chunk
from confaudit.logs.fastpath import SCAN_OK, RecordTable, U8Array, scan_records

#: Chunks decompressed ahead of the one the walk hands on (bounds the memory they hold:
#: 32 chunks of at most 256 KiB of our logs, some 10 MB). Fewer leave the walk waiting for
#: the workers whenever the other threads of an audit hold both cores for a while (at 8,
#: a tenth of a 10^7-sample audit's time).
AHEAD = 32
#: Bytes of the data section checksummed per job.
_CRC_STEP = 1 << 23
#: Bytes of the file kept mapped behind the walk before they are given back.
_RELEASE_STEP = 1 << 25
#: Bytes the data-section checksum may fall behind the walk.
_CRC_LAG = 1 << 26

#: Opcodes that may appear at the top level of the data section.
_DATA_OPS = frozenset(
    {
        rec.OP_HEADER,
        rec.OP_SCHEMA,
        rec.OP_CHANNEL,
        rec.OP_MESSAGE,
        rec.OP_CHUNK,
        rec.OP_MESSAGE_INDEX,
        rec.OP_ATTACHMENT,
        rec.OP_METADATA,
        rec.OP_DATA_END,
    }
)


def _skippable(op: int) -> bool:
    """Whether a record of opcode ``op`` is one a reader skips: opcodes after Data End up
    to 0x7f are reserved for later versions of the format (the specification promises
    them backward compatible within the major version), 0x80-0xff for applications."""
    return op > rec.OP_DATA_END


@dataclass(frozen=True, eq=False)
class Block:
    """Decompressed records of one recovered chunk (``offset`` -1: unchunked messages)."""

    offset: int
    buf: U8Array
    table: RecordTable


@dataclass(frozen=True)
class LostSpan:
    """What a trusted chunk index says about a lost chunk."""

    start_time: int
    end_time: int
    channels: frozenset[int]


#: What the scanned file was: an MCAP file, or a ROS bag turned into a Scan (logs/rosbag.py).
Container = Literal["mcap", "rosbag1", "rosbag2"]


@dataclass
class Scan:
    """Everything recovered from one file, and the damage met on the way."""

    profile: str = ""
    container: Container = "mcap"
    schemas: dict[int, rec.SchemaRecord] = field(default_factory=dict)
    channels: dict[int, rec.ChannelRecord] = field(default_factory=dict)
    blocks: list[Block] = field(default_factory=list)
    attachments: list[rec.AttachmentRecord] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    summary_intact: bool = False
    chunks_total: int | None = None
    chunks_lost: int = 0
    chunks_without_crc: int = 0
    lost_spans: list[LostSpan] = field(default_factory=list)
    crc_failures: int = 0
    truncated: bool = False
    damaged: bool = False
    notes: list[str] = field(default_factory=list)
    #: Attachments found but not usable, by name: why.
    bad_attachments: dict[str, str] = field(default_factory=dict)


#: Receives a recovered block with the schemas and channels known at that point.
BlockSink = Callable[[Block, dict[int, rec.SchemaRecord], dict[int, rec.ChannelRecord]], None]


def _check_magic(data: bytes | mmap.mmap) -> bool:
    """Whether the leading magic is damaged (a flip or two in a file that is MCAP
    otherwise); raises :class:`LogError` for an empty, cut or non-MCAP file."""
    if not len(data):
        raise LogError("empty file: not an MCAP log")
    head = bytes(data[: len(rec.MAGIC)])
    if head == rec.MAGIC:
        return False
    if rec.MAGIC.startswith(head) and len(data) <= len(rec.MAGIC):
        raise LogError(f"MCAP file cut after {len(data)} bytes: no records")
    if not damaged_magic(data):
        raise LogError("not an MCAP file (the MCAP magic bytes are missing)")
    return True


def scan_file(data: bytes) -> Scan:
    """Recover the records of the MCAP file ``data``.

    Raises
    ------
    LogError
        Only when ``data`` is empty or does not start with the MCAP magic (a magic with a
        byte or two damaged, followed by a Header record or matched by the closing magic,
        is read on, and reported as damage); other damage is reported in the returned
        :class:`Scan`.
    """
    bad_magic = _check_magic(data)
    with ThreadPoolExecutor(max_workers=_workers()) as pool:
        return _mark_magic(Walker(data, pool).run(), bad_magic)


def scan_stream(
    data: mmap.mmap, sink: BlockSink, on_summary: Callable[[Walker], None] | None = None
) -> Scan:
    """:func:`scan_file` on a memory-mapped file, each block handed to ``sink`` (in the
    order recovered: file order, but for chunks that only the summary's index finds
    after the walk) instead of kept; the returned :class:`Scan` has no blocks.
    ``on_summary`` is called with the walker once the summary is read, before the walk."""
    bad_magic = _check_magic(data)
    with ThreadPoolExecutor(max_workers=_workers()) as pool:
        walker = Walker(data, pool, sink)
        walker.on_summary = on_summary
        return _mark_magic(walker.run(), bad_magic)


def _mark_magic(scan: Scan, bad_magic: bool) -> Scan:
    if bad_magic:
        scan.damaged = True
        scan.notes.insert(0, "the leading MCAP magic is damaged: the records after it were read")
    return scan


def damaged_magic(data: bytes | mmap.mmap) -> bool:
    """A leading magic hit by a flip or two, in a file that is MCAP otherwise."""
    n = len(rec.MAGIC)
    if len(data) < n + 9:
        return False
    head = bytes(data[:n])
    wrong = sum(a != b for a, b in zip(head, rec.MAGIC, strict=True))
    return wrong <= 2 and (data[n] == rec.OP_HEADER or bytes(data[-n:]) == rec.MAGIC)


def _workers() -> int:
    try:
        return max(1, min(2, len(os.sched_getaffinity(0))))
    except AttributeError:  # no sched_getaffinity on this platform
        return max(1, min(2, os.cpu_count() or 1))


class Walker:
    def __init__(
        self, data: bytes | mmap.mmap, pool: ThreadPoolExecutor, sink: BlockSink | None = None
    ) -> None:
        self.data: bytes = data  # type: ignore[assignment]  # an mmap reads as bytes do
        self.pool = pool
        self.sink = sink
        self.mapped = data if isinstance(data, mmap.mmap) else None
        self.released = 0
        self.on_summary: Callable[[Walker], None] | None = None
        self.arr: U8Array = np.frombuffer(data, np.uint8)
        self.out = Scan()
        self.index: list[rec.ChunkIndexRecord] | None = None
        self.attachment_offsets: list[int] = []
        self.metadata_offsets: list[int] = []
        self.visited: set[int] = set()
        self.recovered: set[int] = set()
        self.seen_chunks = 0
        self.resynced = False
        self.chunk_seen = False
        self.pending: list[bytes] = []
        self.pending_at = 0
        # Chunks met by the walk decompress in the background (zstd, zlib and the
        # numba framing release the GIL); they are collected in file order.
        self.jobs: list[tuple[int, Future[Prepared]]] = []
        self.crc = _RunningCrc(self.data)

    # -- summary -------------------------------------------------------------------------

    def _summary(self) -> int:
        """Load a trusted summary if there is one; return where the data section ends."""
        data, out = self.data, self.out
        footer = rec.read_footer(data)
        if footer is None:
            out.truncated = out.damaged = True
            out.notes.append(
                f"file ends at byte {len(data)} without a footer (truncated): "
                "summary lost, total number of chunks unknown"
            )
            return len(data)
        start = footer.summary_start
        if start == 0:
            return footer.offset
        if not len(rec.MAGIC) <= start <= footer.offset:
            out.damaged = True
            out.notes.append("footer points outside the file: summary ignored")
            return footer.offset
        if footer.summary_crc != 0:
            crc = crc32(memoryview(data)[start : footer.offset + 25])
            if crc != footer.summary_crc:
                out.crc_failures += 1
                out.damaged = True
                out.notes.append("summary CRC mismatch: summary ignored")
                return footer.offset
        try:
            self._read_summary(start, footer.offset)
        except rec.BadRecord:
            self.index = None
            out.damaged = True
            out.notes.append("summary section malformed: summary ignored")
            return footer.offset
        out.summary_intact = True
        return start

    def _read_summary(self, pos: int, end: int) -> None:
        data = self.data
        index: list[rec.ChunkIndexRecord] = []
        schemas: dict[int, rec.SchemaRecord] = {}
        channels: dict[int, rec.ChannelRecord] = {}
        while pos < end:
            if end - pos < 9:
                raise rec.BadRecord
            op, length = rec.record_header(data, pos)
            body, stop = pos + 9, pos + 9 + length
            if stop > end:
                raise rec.BadRecord
            if op == rec.OP_SCHEMA:
                s = rec.read_schema(data, body, stop)
                schemas[s.id] = s
            elif op == rec.OP_CHANNEL:
                c = rec.read_channel(data, body, stop)
                channels[c.id] = c
            elif op == rec.OP_CHUNK_INDEX:
                index.append(rec.read_chunk_index(data, body, stop))
            elif op == rec.OP_ATTACHMENT_INDEX:
                self.attachment_offsets.append(rec.read_record_offset(data, body, stop))
            elif op == rec.OP_METADATA_INDEX:
                self.metadata_offsets.append(rec.read_record_offset(data, body, stop))
            pos = stop
        self.index = sorted(index, key=lambda c: c.offset)
        for s in schemas.values():
            self._add_schema(s)
        for c in channels.values():
            self._add_channel(c)

    # -- records ---------------------------------------------------------------------------

    def _add_schema(self, s: rec.SchemaRecord) -> None:
        old = self.out.schemas.setdefault(s.id, s)
        if old != s:
            self.out.notes.append(f"schema id {s.id} defined twice differently: first kept")

    def _add_channel(self, c: rec.ChannelRecord) -> None:
        old = self.out.channels.setdefault(c.id, c)
        if old != c:
            self.out.notes.append(f"channel id {c.id} defined twice differently: first kept")

    def _flush_pending(self) -> None:
        if self.pending:
            buf = np.frombuffer(b"".join(self.pending), np.uint8)
            self.pending = []
            self._add_block(self.pending_at, buf, scan_records(buf))

    def _add_block(self, offset: int, buf: U8Array, table: RecordTable) -> bool:
        if table.status != SCAN_OK:
            return False
        raw = buf.tobytes() if table.other.shape[0] else b""
        try:
            for op, body, length in table.other.tolist():
                if op == rec.OP_SCHEMA:
                    self._add_schema(rec.read_schema(raw, body, body + length))
                else:
                    self._add_channel(rec.read_channel(raw, body, body + length))
        except rec.BadRecord:
            return False
        block = Block(offset, buf, table)
        if self.sink is None:
            self.out.blocks.append(block)
        else:
            self.sink(block, dict(self.out.schemas), dict(self.out.channels))
        return True

    def _apply(self, pos: int, prep: Prepared, *, quiet: bool) -> bool:
        """Keep a prepared chunk if it is whole; else (unless ``quiet``) record its loss."""
        if prep.buf is not None and prep.table is not None:
            if self._add_block(pos, prep.buf, prep.table):
                self.visited.add(pos)
                self.recovered.add(pos)
                self.out.chunks_without_crc += prep.no_crc
                return True
            prep = Prepared(reason="bad schema or channel record")
        if quiet:
            return False
        self.visited.add(pos)
        self.out.crc_failures += prep.crc_mismatch
        self.out.damaged = True
        self.out.notes.append(f"chunk at byte {pos} lost: {prep.reason}")
        return False

    def _open_chunk(self, pos: int, end: int, *, quiet: bool) -> tuple[bool, int]:
        """Try the chunk record at ``pos`` framed within ``end``, now; return ``(recovered,
        end of its content)``.

        Raises :class:`BadRecord` when the header itself does not frame, and, when
        ``quiet`` (a search candidate, most likely no chunk at all), when it fails at all.
        """
        h = rec.read_chunk_header(self.data, pos, end)
        self._finish_jobs()  # keep schema and channel definitions in file order
        ok = self._apply(pos, prepare_chunk(self.data, h), quiet=quiet)
        if quiet and not ok:
            raise rec.BadRecord
        return ok, h.records_end

    def _finish_jobs(self, keep: int = 0) -> None:
        """Collect the chunks decompressed in the background, in file order, until ``keep``
        are left in flight."""
        while len(self.jobs) > keep:
            pos, job = self.jobs.pop(0)
            if not self._apply(pos, job.result(), quiet=False):
                self.out.chunks_lost += 1
            self._release(pos)

    def _release(self, pos: int) -> None:
        """Give back the mapped pages the walk is done with (below ``pos`` and checksummed)."""
        if self.mapped is None:
            return
        upto = min(pos, self.crc.done) if self.crc.wanted else pos
        upto -= upto % mmap.PAGESIZE
        if upto - self.released >= _RELEASE_STEP:
            self.mapped.madvise(mmap.MADV_DONTNEED, self.released, upto - self.released)
            self.released = upto

    # -- walk --------------------------------------------------------------------------------

    def run(self) -> Scan:
        limit = self._summary()
        # the data-section CRC is taken beside the walk, when the file has an end to check
        self.crc.wanted = not self.out.truncated
        if self.on_summary is not None:
            self.on_summary(self)
        try:
            self._walk(len(rec.MAGIC), limit)
            self._flush_pending()
            self._finish_jobs()
            self._sweep_index(limit)
        finally:
            self.crc.close()
        self.out.blocks.sort(key=lambda b: b.offset)
        self._count()
        return self.out

    def _walk(self, pos: int, limit: int) -> None:
        data = self.data
        while pos < limit:
            if limit - pos < 9:
                self._stray(pos, limit)
                return
            op, length = rec.record_header(data, pos)
            body = pos + 9
            stop = body + length
            nxt: int | None
            if stop > limit or not (op in _DATA_OPS or _skippable(op)):
                nxt = self._resync(pos, limit)
            elif op < 0x80 and op not in _DATA_OPS and not self._plausible(stop, limit):
                nxt = self._resync(pos, limit)  # a hit opcode, not a record to skip
            else:
                try:
                    nxt = self._record(op, pos, body, stop, limit)
                except rec.BadRecord:
                    nxt = self._resync(pos, limit)
            if nxt is None:
                return
            pos = nxt
            self.crc.feed(pos)

    def _stray(self, pos: int, limit: int) -> None:
        if not self.out.truncated:
            self.out.damaged = True
            self.out.notes.append(f"{limit - pos} stray bytes at the end of the data section")

    def _record(self, op: int, pos: int, body: int, stop: int, limit: int) -> int | None:
        """Handle one framed record; return where the next one starts (None: stop)."""
        data, out = self.data, self.out
        if op != rec.OP_MESSAGE:
            self._flush_pending()
        if op == rec.OP_MESSAGE:
            # Unchunked messages come after their channel and never after a chunk:
            # anything else is a damaged record (e.g. a chunk whose opcode was hit).
            if stop - body < 22 or self.chunk_seen:
                raise rec.BadRecord
            if rec.Cursor(data, body, stop).u16() not in out.channels:
                raise rec.BadRecord
            if not self.pending:
                self.pending_at = pos
            self.pending.append(data[pos:stop])
        elif op == rec.OP_CHUNK:
            h = rec.read_chunk_header(data, pos, stop)
            self.chunk_seen = True
            self.seen_chunks += 1
            self.visited.add(pos)
            self.jobs.append((pos, self.pool.submit(prepare_chunk, self.data, h)))
            self._finish_jobs(AHEAD)
            content_end = h.records_end
            if stop > content_end and not self._plausible(stop, limit):
                # The length field may be the damaged part: look again from the content end.
                return self._resync(content_end, limit)
        elif op == rec.OP_MESSAGE_INDEX:
            # bytes after the known fields are padding if a record can start after them
            rec.check_message_index(data, body, stop, tail_ok=lambda: self._plausible(stop, limit))
        elif op == rec.OP_SCHEMA:
            s = rec.read_schema(data, body, stop, tail_ok=lambda: self._plausible(stop, limit))
            self._add_schema(s)
        elif op == rec.OP_CHANNEL:
            c = rec.read_channel(data, body, stop, tail_ok=lambda: self._plausible(stop, limit))
            self._add_channel(c)
        elif op == rec.OP_ATTACHMENT:
            self._attachment(body, stop)
            self.visited.add(pos)
        elif op == rec.OP_METADATA:
            m = rec.read_metadata(data, body, stop, tail_ok=lambda: self._plausible(stop, limit))
            out.metadata.append(m)
            self.visited.add(pos)
        elif op == rec.OP_HEADER:
            if pos != len(rec.MAGIC):
                raise rec.BadRecord
            out.profile = rec.Cursor(data, body, stop).string()
        elif _skippable(op):
            # A private record or one of a later version of the format, or a chunk whose
            # opcode was hit: recover it if it is one.
            try:
                _, end = self._open_chunk(pos, limit, quiet=True)
            except rec.BadRecord:
                if self._looks_like_chunk(pos, stop):
                    out.damaged = True
                    out.chunks_lost += 1
                    self.seen_chunks += 1
                    out.notes.append(
                        f"chunk at byte {pos} lost: its opcode and records are damaged"
                    )
                else:
                    out.notes.append(f"record of unknown opcode 0x{op:02x} at byte {pos} skipped")
            else:
                self._damaged_chunk_header(pos)
                return self._after(pos, end, limit)
        elif op == rec.OP_DATA_END:
            if stop - body != 4 or (stop < limit and data[stop] not in rec.AFTER_DATA_END):
                raise rec.BadRecord
            crc = rec.read_u32(data, body, stop)
            actual = self.crc.value(pos)
            if crc != 0 and actual != crc:
                out.crc_failures += 1
                out.damaged = True
                out.notes.append("data section CRC mismatch")
            return None
        return stop

    def _plausible(self, pos: int, limit: int) -> bool:
        """Whether a record can start at ``pos`` (a chunk's header must frame)."""
        if pos == limit:
            return True
        if limit - pos < 9:
            return False
        op, length = rec.record_header(self.data, pos)
        if not (op in _DATA_OPS or _skippable(op)) or length > limit - pos - 9:
            return False
        if op == rec.OP_CHUNK:
            try:
                rec.read_chunk_header(self.data, pos, pos + 9 + length)
            except rec.BadRecord:
                return False
        return True

    def _after(self, pos: int, content_end: int, limit: int) -> int:
        """Where the walk goes on after a chunk recovered by its inner sizes.

        Its length field and its records-length field disagree when one was hit: take
        the nearer end at which a record can start (else the nearer one, where the walk
        will search again).
        """
        _, length = rec.record_header(self.data, pos)
        ends = sorted({e for e in (pos + 9 + length, content_end) if pos < e <= limit})
        return next((e for e in ends if self._plausible(e, limit)), ends[0])

    def _attachment(self, body: int, stop: int) -> None:
        att, ok = rec.read_attachment(self.data, body, stop)
        if ok:
            self.out.attachments.append(att)
        else:
            self.out.crc_failures += 1
            self.out.damaged = True
            self.out.notes.append(f"attachment {att.name!r} CRC mismatch: ignored")
            self.out.bad_attachments.setdefault(att.name, "its CRC does not match (corrupt)")

    # -- recovery ----------------------------------------------------------------------------

    def _damaged_chunk_header(self, pos: int) -> None:
        self.chunk_seen = True
        self.seen_chunks += 1
        self.out.damaged = True
        self.out.notes.append(
            f"chunk at byte {pos} recovered although its record header is damaged"
        )

    def _resync(self, start: int, limit: int) -> int | None:
        """Continue at the first chunk from ``start`` on that validates; None if none does.

        The record at ``start`` itself is tried first as a chunk framed by its inner sizes
        (its opcode or length field may be the damaged part).
        """
        self._flush_pending()
        self.out.damaged = True
        self.resynced = True
        if self.index is not None:
            for entry in self.index:
                if entry.offset < start or entry.offset in self.visited:
                    continue
                self.seen_chunks += 1
                try:
                    ok, end = self._open_chunk(
                        entry.offset, min(limit, entry.offset + entry.length), quiet=False
                    )
                except rec.BadRecord:
                    self.visited.add(entry.offset)
                    continue
                if ok:
                    self._resumed(start, entry.offset, "summary index")
                    return end
            return None
        if start not in self.visited and start + 9 + 40 <= limit:
            try:
                _, end = self._open_chunk(start, limit, quiet=True)
            except rec.BadRecord:
                pass
            else:
                self._damaged_chunk_header(start)
                return self._after(start, end, limit)
        if self._looks_like_chunk(start, limit):
            self.out.chunks_lost += 1
            self.seen_chunks += 1
        for cand in chunk_candidates(self.arr, start + 1, limit):
            try:
                _, end = self._open_chunk(cand, limit, quiet=True)
            except rec.BadRecord:
                continue
            self.chunk_seen = True
            self.seen_chunks += 1
            self._resumed(start, cand, "found by search")
            return self._after(cand, end, limit)
        what = "cut by the end of the file" if self.out.truncated else "unreadable"
        self.out.notes.append(f"records from byte {start} on {what}: lost")
        return None

    def _looks_like_chunk(self, pos: int, limit: int) -> bool:
        """Whether the unreadable record at ``pos`` was a chunk (counted lost)."""
        if self.data[pos] == rec.OP_CHUNK:
            return True
        try:
            rec.read_chunk_header(self.data, pos, limit)
        except rec.BadRecord:
            return False
        return True

    def _resumed(self, start: int, offset: int, how: str) -> None:
        if offset > start:
            self.out.notes.append(
                f"records unreadable from byte {start}: resumed at the chunk at byte "
                f"{offset} ({how})"
            )

    def _sweep_index(self, limit: int) -> None:
        """Chunks, attachments and metadata of a trusted summary that the walk skipped."""
        if self.index is None:
            return
        for entry in self.index:
            if entry.offset in self.visited:
                continue
            try:
                self._open_chunk(entry.offset, min(limit, entry.offset + entry.length), quiet=False)
            except rec.BadRecord:
                self.visited.add(entry.offset)
        for offset in self.attachment_offsets:
            if offset not in self.visited:
                self._indexed(offset, rec.OP_ATTACHMENT, limit)
        for offset in self.metadata_offsets:
            if offset not in self.visited:
                self._indexed(offset, rec.OP_METADATA, limit)

    def _indexed(self, offset: int, op: int, limit: int) -> None:
        if not 8 <= offset <= limit - 9:
            return
        got, length = rec.record_header(self.data, offset)
        if got != op or length > limit - offset - 9:
            return
        try:
            if op == rec.OP_ATTACHMENT:
                self._attachment(offset + 9, offset + 9 + length)
            else:
                self.out.metadata.append(
                    rec.read_metadata(self.data, offset + 9, offset + 9 + length)
                )
        except rec.BadRecord:
            self.out.notes.append(f"indexed record at byte {offset} unreadable")

    def _count(self) -> None:
        out = self.out
        if self.index is not None:
            offsets = {c.offset for c in self.index}
            out.chunks_total = len(offsets)
            out.chunks_lost = len(offsets - self.recovered)
            out.lost_spans = [
                LostSpan(c.start_time, c.end_time, c.channels)
                for c in self.index
                if c.offset not in self.recovered
            ]
        elif not out.truncated and not self.resynced:
            out.chunks_total = self.seen_chunks
        if out.chunks_lost:
            out.damaged = True
        if out.chunks_without_crc:
            out.notes.append(
                f"{out.chunks_without_crc} chunks carry no CRC: corruption inside them "
                "cannot be detected"
            )


class _RunningCrc:
    """The CRC-32 of ``data[:pos]``, taken range by range on a thread of its own (zlib
    releases the GIL) as the walk moves on (:meth:`feed`), read with :meth:`value`. The
    walk waits when the checksum falls :data:`_CRC_LAG` bytes behind it, so that the pages
    it must keep mapped for the checksum stay bounded."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.wanted = True
        self.fed = 0  # bytes handed to the thread
        self.done = 0  # bytes checksummed
        self.crc = 0
        self.pool = ThreadPoolExecutor(max_workers=1)
        self.jobs: deque[Future[None]] = deque()

    def _run(self, a: int, b: int) -> None:
        self.crc = crc32(memoryview(self.data)[a:b], self.crc)
        self.done = b

    def feed(self, pos: int, *, step: int = _CRC_STEP) -> None:
        if self.wanted and pos - self.fed >= step:
            self.jobs.append(self.pool.submit(self._run, self.fed, pos))
            self.fed = pos
            while self.jobs and (self.jobs[0].done() or self.fed - self.done > _CRC_LAG):
                self.jobs.popleft().result()

    def value(self, pos: int) -> int:
        """CRC-32 of ``data[:pos]``."""
        if pos < self.fed:  # the walk went back (it does not): start again
            self.wait()
            self.fed = self.done = self.crc = 0
        if pos > self.fed:
            self.wanted = True
            self.feed(pos, step=0)
        self.wait()
        return self.crc

    def wait(self) -> None:
        while self.jobs:
            self.jobs.popleft().result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
