"""Rewrite an MCAP file record by record: pad records, unchunk, drop the summary.

A test writer independent of confaudit's reader: records are parsed and serialised by
the ``mcap`` library's record classes; every offset, length and CRC that a change moves
(Message Index entries, Chunk Index, Attachment/Metadata Index, Summary Offset, Data End,
Footer) is recomputed. Padding is what the MCAP specification lets a later writer append
to a record: bytes after its known fields, counted in its length (here ``01 ff ff``, the
conformance suite's). Message, Data End and Footer records are never extended (the
specification says so: their sizes are fixed or their payload runs to the end).
"""

from __future__ import annotations

import io
import struct
import zlib

import lz4.frame
import zstandard
from mcap import records as r
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode

PAD = b"\x01\xff\xff"
_PADDED = {
    Opcode.HEADER,
    Opcode.SCHEMA,
    Opcode.CHANNEL,
    Opcode.ATTACHMENT,
    Opcode.ATTACHMENT_INDEX,
    Opcode.CHUNK_INDEX,
    Opcode.MESSAGE_INDEX,
    Opcode.METADATA,
    Opcode.METADATA_INDEX,
    Opcode.SUMMARY_OFFSET,
    Opcode.STATISTICS,
}
_SUMMARY = {
    Opcode.SCHEMA,
    Opcode.CHANNEL,
    Opcode.STATISTICS,
    Opcode.CHUNK_INDEX,
    Opcode.ATTACHMENT_INDEX,
    Opcode.METADATA_INDEX,
    Opcode.SUMMARY_OFFSET,
}
_CLASSES = {
    Opcode.CHUNK: r.Chunk,
    Opcode.MESSAGE_INDEX: r.MessageIndex,
    Opcode.CHUNK_INDEX: r.ChunkIndex,
    Opcode.ATTACHMENT_INDEX: r.AttachmentIndex,
    Opcode.METADATA_INDEX: r.MetadataIndex,
    Opcode.SUMMARY_OFFSET: r.SummaryOffset,
    Opcode.STATISTICS: r.Statistics,
    Opcode.FOOTER: r.Footer,
}


def _frame(buf: bytes, start: int, stop: int) -> list[tuple[int, int, bytes]]:
    out = []
    pos = start
    while pos < stop:
        op, length = struct.unpack_from("<BQ", buf, pos)
        out.append((pos, op, buf[pos + 9 : pos + 9 + length]))
        pos += 9 + length
    return out


def _parse(op: int, body: bytes):  # type: ignore[no-untyped-def]
    return _CLASSES[op].read(ReadDataStream(io.BytesIO(body)))


def _bytes(record: r.McapRecord) -> bytes:
    rb = RecordBuilder()
    record.write(rb)
    return bytes(rb.end())


def _emit(out: bytearray, op: int, body: bytes, pad: bool) -> None:
    if pad and op in _PADDED:
        body += PAD
    out += struct.pack("<BQ", op, len(body)) + body


def _decompress(c: r.Chunk) -> bytes:
    if c.compression == "zstd":
        return bytes(zstandard.ZstdDecompressor().decompress(c.data, c.uncompressed_size))
    if c.compression == "lz4":
        return bytes(lz4.frame.decompress(c.data))
    return bytes(c.data)


def rewrite(
    raw: bytes,
    *,
    pad: bool,
    pad_chunks: bool = False,
    chunked: bool = True,
    summary: bool = True,
    extra: tuple[tuple[int, bytes], ...] = (),
) -> bytes:
    """``raw`` with its top-level records padded (``pad``) and the Schema and Channel
    records inside its chunks (``pad_chunks``), its chunks' records moved to the top level
    (not ``chunked``) and its summary dropped (not ``summary``); chunks are written
    uncompressed. ``extra`` records ``(opcode, body)`` follow the Header (records of a
    later version of the format, 0x10-0x7f, or private ones, 0x80-0xff, which a reader
    skips). (The ``mcap`` library's own reader does not skip padding inside chunks.)"""
    magic = raw[:8]
    out = bytearray(magic)
    new: dict[int, int] = {}  # old offset of a top-level record -> new offset
    inner: dict[int, int] = {}  # the last chunk's record offsets, old -> new
    chunk_size: dict[int, int] = {}  # old chunk offset -> new uncompressed size
    summary_start = 0
    for pos, op, body in _frame(raw, 8, len(raw) - 8):
        new[pos] = len(out)
        in_summary = summary_start and pos >= summary_start
        if in_summary and not summary and op != Opcode.FOOTER:
            continue
        if op == Opcode.CHUNK:
            c = _parse(op, body)
            data = _decompress(c)
            content = bytearray()
            inner = {}
            for ipos, iop, ibody in _frame(data, 0, len(data)):
                inner[ipos] = len(content)
                inside = pad_chunks or (pad and not chunked)
                _emit(content, iop, ibody, inside and iop in (Opcode.SCHEMA, Opcode.CHANNEL))
            if not chunked:
                out += content
                continue
            chunk_size[pos] = len(content)
            crc = zlib.crc32(content) if c.uncompressed_crc else 0
            c = r.Chunk(
                "", bytes(content), c.message_end_time, c.message_start_time, crc, len(content)
            )
            out += _bytes(c)
            continue
        if op == Opcode.MESSAGE_INDEX:
            if not chunked:
                continue
            m = _parse(op, body)
            m.records = [(t, inner[o]) for t, o in m.records]
            body = _bytes(m)[9:]
        elif op == Opcode.CHUNK_INDEX:
            if not chunked:
                continue
            ci = _parse(op, body)
            end = ci.chunk_start_offset + ci.chunk_length
            ci.message_index_length = new[end + ci.message_index_length] - new[end]
            ci.message_index_offsets = {k: new[v] for k, v in ci.message_index_offsets.items()}
            ci.compressed_size = ci.uncompressed_size = chunk_size[ci.chunk_start_offset]
            ci.compression = ""
            ci.chunk_length = new[end] - new[ci.chunk_start_offset]
            ci.chunk_start_offset = new[ci.chunk_start_offset]
            body = _bytes(ci)[9:]
        elif op in (Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX):
            x = _parse(op, body)
            x.length = _after(new, raw, x.offset) - new[x.offset]
            x.offset = new[x.offset]
            body = _bytes(x)[9:]
        elif op == Opcode.SUMMARY_OFFSET:
            s = _parse(op, body)
            if s.group_opcode == Opcode.CHUNK_INDEX and not chunked:
                continue
            s.group_length = new[s.group_start + s.group_length] - new[s.group_start]
            s.group_start = new[s.group_start]
            body = _bytes(s)[9:]
        elif op == Opcode.STATISTICS and not chunked:
            st = _parse(op, body)
            st.chunk_count = 0
            body = _bytes(st)[9:]
        elif op == Opcode.DATA_END:
            crc = struct.unpack_from("<I", body)[0]
            body = struct.pack("<I", zlib.crc32(out) if crc else 0)
            summary_start = pos + 9 + 4
        elif op == Opcode.FOOTER:
            f = _parse(op, body)
            start = new.get(f.summary_start, 0) if summary and f.summary_start else 0
            offsets = new.get(f.summary_offset_start, 0) if summary and start else 0
            head = struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offsets)
            crc = zlib.crc32(bytes(out[start:]) + head) if start and f.summary_crc else 0
            out += head + struct.pack("<I", crc)
            continue
        _emit(out, op, body, pad)
        if op == Opcode.HEADER:
            for xop, xbody in extra:
                _emit(out, xop, xbody, False)
    return bytes(out + magic)


def _after(new: dict[int, int], raw: bytes, old: int) -> int:
    """New offset of the record after the one at ``old``."""
    return new[old + 9 + struct.unpack_from("<Q", raw, old + 1)[0]]
