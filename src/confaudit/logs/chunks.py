"""One chunk record: decompress, check and frame it; find chunk headers in damaged bytes.

A chunk counts only if it decompresses (``zstd``, ``lz4`` or none, as its header says) to
exactly its declared size, its CRC matches when the writer stored one, and its records
frame exactly (MCAP specification, "Chunk"). Nothing here touches shared state, so chunks
can be prepared on worker threads.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import lz4.frame
import numpy as np
import zstandard

from confaudit.logs import records as rec
from confaudit.logs._crc import crc32
from confaudit.logs.fastpath import SCAN_OK, RecordTable, U8Array, scan_records

#: Largest decompressed chunk accepted (a corrupt size field must not allocate more).
MAX_CHUNK_BYTES = 1 << 30
_SEARCH_WINDOW = 1 << 22


@dataclass(frozen=True, eq=False)
class Prepared:
    """A chunk after decompression, CRC check and framing (or why it failed)."""

    buf: U8Array | None = None
    table: RecordTable | None = None
    reason: str = ""
    crc_mismatch: bool = False
    no_crc: bool = False


def prepare_chunk(data: bytes, h: rec.ChunkHeader) -> Prepared:
    """Decompress, check and frame one chunk (thread-safe: touches no shared state)."""
    compressed = memoryview(data)[h.records_start : h.records_end]
    size = h.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        return Prepared(reason=f"declares {size} bytes uncompressed")
    try:
        if h.compression == "":
            if len(compressed) != size:
                return Prepared(reason="uncompressed chunk size disagrees with its header")
            raw = bytes(compressed)
        elif h.compression == "zstd":
            declared = zstandard.frame_content_size(compressed)
            if declared not in (-1, size):
                return Prepared(reason="zstd frame size disagrees with the chunk header")
            raw = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=size)
        elif h.compression == "lz4":
            dec = lz4.frame.LZ4FrameDecompressor()
            raw = dec.decompress(compressed, max_length=size)
            if not dec.eof:
                return Prepared(reason="lz4 frame longer than declared")
        else:
            return Prepared(reason=f"unknown compression {h.compression!r}")
    except (zstandard.ZstdError, RuntimeError, ValueError, OverflowError) as exc:
        return Prepared(reason=f"decompression failed ({type(exc).__name__})")
    if len(raw) != size:
        return Prepared(reason="decompressed size disagrees with the chunk header")
    if h.uncompressed_crc != 0 and crc32(raw) != h.uncompressed_crc:
        return Prepared(reason="CRC mismatch", crc_mismatch=True)
    buf = np.frombuffer(raw, np.uint8)
    table = scan_records(buf)
    if table.status != SCAN_OK:
        return Prepared(reason="bad record lengths")
    return Prepared(buf=buf, table=table, no_crc=h.uncompressed_crc == 0)


def chunk_candidates(arr: U8Array, start: int, limit: int) -> Iterator[int]:
    """Offsets that could open a Chunk record, in file order."""
    lo = start
    while lo < limit:
        hi = min(limit, lo + _SEARCH_WINDOW)
        pos = np.flatnonzero(arr[lo:hi] == rec.OP_CHUNK) + lo
        pos = pos[pos + 9 + 40 <= limit]
        if pos.size:
            size = _gather(arr, pos + 37, 4)  # compression name length
            yield from pos[(size == 0) | (size == 3) | (size == 4)].tolist()
        lo = hi


def _gather(arr: U8Array, pos: np.ndarray, width: int) -> np.ndarray:
    """Little-endian unsigned integers of ``width`` bytes at each of ``pos``."""
    raw = arr[pos[:, None] + np.arange(width)]
    values: np.ndarray = raw.view(f"<u{width}").ravel().astype(np.uint64)
    return values
