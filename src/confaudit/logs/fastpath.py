"""Fixed-layout parsing of decompressed MCAP chunk bytes with numba, no per-message objects.

A decompressed chunk is a run of records ``opcode u8, length u64, body``; a Message
record (opcode ``0x05``) has the body ``channel_id u16, sequence u32, log_time u64,
publish_time u64, data`` (MCAP specification, "Message"). :func:`scan_records` lists
every message of a chunk as index arrays into the chunk buffer; the ``decode_*``
functions turn the payloads of one channel into a ``(messages, n)`` float64 array when
every payload has exactly the fixed layout of LOG_LAYOUT.md:

* protobuf ``repeated double FIELD = N`` alone in its message: ``tag, varint(8n), n doubles``
  (one packed run, the encoding of ``SerializeToString()``), or an empty payload;
* CDR little-endian ``std_msgs/msg/Float64MultiArray`` with an empty ``layout.dim``:
  ``00 01 xx xx``, ``dim`` length 0, ``data_offset``, ``n``, padding, ``n`` doubles;
* JSON ``{"FIELD": [numbers]}`` (any JSON whitespace), numbers in JSON's grammar or the
  ``NaN``/``Infinity``/``-Infinity`` that Python's :mod:`json` reads.

A decoder returns ``None`` as soon as one payload deviates from its layout (or payloads
differ in length); the caller then decodes the channel with the ``mcap`` library's decoders,
which accept everything these layouts accept and give the same numbers, so the fast path
never changes a result, it only skips Python objects.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]
F64Array = npt.NDArray[np.float64]

#: :func:`scan_records` status: every record framed correctly.
SCAN_OK = 0
#: A record header (9 bytes) is cut by the end of the buffer.
SCAN_CUT_HEADER = 1
#: A record's length runs past the end of the buffer.
SCAN_BAD_LENGTH = 2
#: A Message record is shorter than its 22-byte fixed part.
SCAN_SHORT_MESSAGE = 3
#: (internal) more Schema/Channel records than the table had room for: scanned again.
_SCAN_MORE_OTHER = -1
#: Room for Schema and Channel records in a first scan (a chunk rarely holds any).
_OTHER_ROOM = 64

_OP_MESSAGE = 5
_OP_SCHEMA = 3
_OP_CHANNEL = 4
_MESSAGE_FIXED = 22


@kernel()
def _u32(b: U8Array, i: int) -> Any:
    return (
        np.int64(b[i])
        | (np.int64(b[i + 1]) << 8)
        | (np.int64(b[i + 2]) << 16)
        | (np.int64(b[i + 3]) << 24)
    )


@kernel()
def _u64(b: U8Array, i: int) -> np.uint64:
    v = np.uint64(0)
    for j in range(8):
        v |= np.uint64(b[i + j]) << np.uint64(8 * j)
    return v


@kernel()
def _scan(
    buf: U8Array,
    chan: I64Array,
    logt: I64Array,
    poff: I64Array,
    plen: I64Array,
    other: I64Array,
) -> tuple[int, int, int]:
    """Frame the records and index them in one pass; ``(status, n_msg, n_other)``.

    The message tables have room for every Message record the buffer can hold (at least
    9 + 22 bytes each), so one walk along the chain of lengths does: the walk is
    latency-bound, each position waiting for the length read before it. On the first
    framing error the status says which, and what was filled is not to be used;
    ``_SCAN_MORE_OTHER`` says that ``other`` was too short.
    """
    n = buf.shape[0]
    pos = 0
    i = 0
    j = 0
    while pos < n:
        if n - pos < 9:
            return SCAN_CUT_HEADER, i, j
        length = _u64(buf, pos + 1)
        if length > np.uint64(n - pos - 9):
            return SCAN_BAD_LENGTH, i, j
        op = buf[pos]
        body = pos + 9
        if op == _OP_MESSAGE:
            if length < np.uint64(_MESSAGE_FIXED):
                return SCAN_SHORT_MESSAGE, i, j
            chan[i] = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            # log_time is u64 on disk; ns since the epoch fit int64 until 2262.
            logt[i] = np.int64(_u64(buf, body + 6))
            poff[i] = body + _MESSAGE_FIXED
            plen[i] = int(length) - _MESSAGE_FIXED
            i += 1
        elif op == _OP_SCHEMA or op == _OP_CHANNEL:  # noqa: SIM109 (numba)
            if j == other.shape[0]:
                return _SCAN_MORE_OTHER, i, j
            other[j, 0] = op
            other[j, 1] = body
            other[j, 2] = int(length)
            j += 1
        pos = body + int(length)
    return SCAN_OK, i, j


@_scan.twin
def _scan_twin(
    buf: U8Array,
    chan: I64Array,
    logt: I64Array,
    poff: I64Array,
    plen: I64Array,
    other: I64Array,
) -> tuple[int, int, int]:
    """:func:`_scan` without numba: the walk along the lengths on Python ints (a record
    takes a fraction of a microsecond), then the tables filled by whole-array gathers."""
    data = buf.tobytes()
    n = len(data)
    header = struct.Struct("<BQ").unpack_from
    bodies: list[int] = []
    lengths: list[int] = []
    others: list[tuple[int, int, int]] = []
    room = other.shape[0]
    status = SCAN_OK
    pos = 0
    while pos < n:
        if n - pos < 9:
            status = SCAN_CUT_HEADER
            break
        op, length = header(data, pos)
        if length > n - pos - 9:
            status = SCAN_BAD_LENGTH
            break
        body = pos + 9
        if op == _OP_MESSAGE:
            if length < _MESSAGE_FIXED:
                status = SCAN_SHORT_MESSAGE
                break
            bodies.append(body)
            lengths.append(length)
        elif op == _OP_SCHEMA or op == _OP_CHANNEL:  # noqa: SIM109 (as the kernel)
            if len(others) == room:
                status = _SCAN_MORE_OTHER
                break
            others.append((op, body, length))
        pos = body + length
    i = len(bodies)
    if i:
        at = np.array(bodies, np.int64)
        chan[:i] = buf[at].astype(np.int64) | (buf[at + 1].astype(np.int64) << 8)
        stamp = buf[(at + 6)[:, None] + np.arange(8)].copy().view("<u8").ravel()
        logt[:i] = stamp.astype(np.int64)  # the kernel's np.int64(u64): wraps the same
        poff[:i] = at + _MESSAGE_FIXED
        plen[:i] = np.array(lengths, np.int64) - _MESSAGE_FIXED
    if others:
        other[: len(others)] = np.array(others, np.int64)
    return status, i, len(others)


@dataclass(frozen=True, eq=False)
class RecordTable:
    """The records of one decompressed chunk (or of a run of unchunked records).

    Attributes
    ----------
    status
        ``SCAN_OK`` or the first framing error met (then the tables hold nothing).
    channel, log_time, offset, length
        One entry per Message record in record order: channel id, log time (ns),
        payload offset into the buffer and payload length.
    other
        ``(k, 3)`` rows ``opcode, body offset, body length`` of the Schema and Channel
        records, which Python parses.
    """

    status: int
    channel: I64Array
    log_time: I64Array
    offset: I64Array
    length: I64Array
    other: I64Array


def scan_records(buf: U8Array) -> RecordTable:
    """Frame the records of ``buf`` (a decompressed chunk) and index its messages."""
    n = buf.shape[0]
    # room for every message the buffer can hold: one pass (_scan)
    chan = np.empty(n // (9 + _MESSAGE_FIXED), np.int64)
    logt = np.empty_like(chan)
    poff = np.empty_like(chan)
    plen = np.empty_like(chan)
    other = np.empty((min(n // 9, _OTHER_ROOM), 3), np.int64)
    status, n_msg, n_other = _scan(buf, chan, logt, poff, plen, other)
    if status == _SCAN_MORE_OTHER:  # room for every record then (9 bytes at least)
        other = np.empty((n // 9, 3), np.int64)
        status, n_msg, n_other = _scan(buf, chan, logt, poff, plen, other)
    if status != SCAN_OK:
        n_msg = n_other = 0
    return RecordTable(
        status, chan[:n_msg], logt[:n_msg], poff[:n_msg], plen[:n_msg], other[:n_other]
    )


@kernel()
def _copy_rows(buf: U8Array, start: I64Array, nbytes: int, out: U8Array) -> None:
    for i in range(start.shape[0]):
        s = start[i]
        for j in range(nbytes):
            out[i, j] = buf[s + j]


@_copy_rows.twin
def _copy_rows_twin(buf: U8Array, start: I64Array, nbytes: int, out: U8Array) -> None:
    out[:] = buf[start[:, None] + np.arange(nbytes)]


def _rows(buf: U8Array, start: I64Array, n: int) -> F64Array:
    raw = np.empty((start.shape[0], 8 * n), np.uint8)
    _copy_rows(buf, start, 8 * n, raw)
    return raw.view("<f8").astype(np.float64, copy=False).reshape(start.shape[0], n)


@kernel(inline="always")
def protobuf_doubles(buf: U8Array, p: int, m: int, tag: int) -> tuple[int, int]:
    """``(start of the doubles, n)`` of the ``m``-byte payload ``tag varint(8n) doubles``
    at ``buf[p]`` (``m > 0``), or ``(-1, -1)`` if it deviates from that layout."""
    if buf[p] != tag:
        return -1, -1
    if m >= 2:
        # the usual one-byte length, decided without the varint loop (the same answer)
        b1 = np.int64(buf[p + 1])
        if b1 < 0x80 and (b1 & 7) == 0 and m == b1 + 2:
            return p + 2, int(b1 >> 3)
    size = np.int64(0)
    shift = 0
    q = p + 1
    end = p + m
    done = False
    while q < end and shift < 35:
        b = np.int64(buf[q])
        size |= (b & 0x7F) << shift
        q += 1
        shift += 7
        if b < 0x80:
            done = True
            break
    if not done or size % 8 != 0 or q + size != end:
        return -1, -1
    return q, int(size // 8)


@kernel()
def _protobuf_starts(
    buf: U8Array, poff: I64Array, plen: I64Array, tag: int, start: I64Array
) -> int:
    """Data offsets of ``tag varint(8n) doubles`` payloads; return n, or -1 on any deviation."""
    n_common = -1
    for i in range(poff.shape[0]):
        p = poff[i]
        m = plen[i]
        if m == 0:
            n = 0
            start[i] = p
        else:
            q, n = protobuf_doubles(buf, p, m, tag)
            if q < 0:
                return -1
            start[i] = q
        if n_common == -1:
            n_common = n
        elif n != n_common:
            return -1
    return n_common


def decode_protobuf_packed(
    buf: U8Array, offset: I64Array, length: I64Array, field_number: int
) -> F64Array | None:
    """Values of ``repeated double`` field ``field_number`` (the message's only field).

    Returns ``None`` when a payload is not exactly one packed run (or lengths differ).
    """
    if not 1 <= field_number <= 15:
        return None  # the tag would not fit one byte
    start = np.empty(offset.shape[0], np.int64)
    n = _protobuf_starts(buf, offset, length, (field_number << 3) | 2, start)
    if n < 0:
        return None if offset.shape[0] else np.empty((0, 0))
    return _rows(buf, start, n)


@kernel()
def _cdr_starts(buf: U8Array, poff: I64Array, plen: I64Array, start: I64Array) -> int:
    n_common = -1
    for i in range(poff.shape[0]):
        p = poff[i]
        m = plen[i]
        # Encapsulation CDR_LE (kind 1); the option bytes are ignored, as by mcap_ros2.
        if m < 16 or buf[p] != 0 or buf[p + 1] != 1:
            return -1
        if _u32(buf, p + 4) != 0:  # layout.dim must be empty
            return -1
        n = _u32(buf, p + 12)
        if n == 0:
            start[i] = p + 16
        else:
            # The float64s start 8-aligned from the end of the 4-byte header: offset 20.
            if m < 20 + 8 * n:
                return -1
            start[i] = p + 20
        if n_common == -1:
            n_common = n
        elif n != n_common:
            return -1
    return n_common


def decode_cdr_float64_multiarray(
    buf: U8Array, offset: I64Array, length: I64Array
) -> F64Array | None:
    """``data`` of little-endian CDR ``Float64MultiArray`` payloads with no layout dims."""
    start = np.empty(offset.shape[0], np.int64)
    n = _cdr_starts(buf, offset, length, start)
    if n < 0:
        return None if offset.shape[0] else np.empty((0, 0))
    return _rows(buf, start, n)


@kernel()
def _is_ws(c: int) -> bool:
    return c == 32 or c == 9 or c == 10 or c == 13


@kernel()
def _skip_ws(buf: U8Array, q: int, end: int) -> int:
    while q < end and _is_ws(buf[q]):
        q += 1
    return q


@kernel()
def _digits(buf: U8Array, q: int, end: int) -> int:
    while q < end and 48 <= buf[q] <= 57:
        q += 1
    return q


@kernel()
def _literal(buf: U8Array, q: int, end: int, word: U8Array) -> bool:
    if q + word.shape[0] > end:
        return False
    for j in range(word.shape[0]):  # noqa: SIM110 (numba)
        if buf[q + j] != word[j]:
            return False
    return True


@kernel()
def _number_end(buf: U8Array, q: int, end: int, nan: U8Array, inf: U8Array) -> Any:
    """End of the number token at ``q`` in Python-json's grammar, or -1.

    Rejected although Python's json reads them, so that the library path decides:
    ``-0`` (an int, hence +0.0 there) and integers of more than 308 digits (which
    overflow float conversion there instead of becoming inf).
    """
    if _literal(buf, q, end, nan):
        return q + nan.shape[0]
    neg = q < end and buf[q] == 45
    if neg:
        q += 1
    if _literal(buf, q, end, inf):
        return q + inf.shape[0]
    if q >= end:
        return -1
    first = q
    if buf[q] == 48:
        q += 1
    elif 49 <= buf[q] <= 57:
        q = _digits(buf, q, end)
    else:
        return -1
    int_digits = q - first
    is_int = True
    if q < end and buf[q] == 46:
        r = _digits(buf, q + 1, end)
        if r == q + 1:
            return -1
        q = r
        is_int = False
    if q < end and (buf[q] == 101 or buf[q] == 69):
        q += 1
        if q < end and (buf[q] == 43 or buf[q] == 45):
            q += 1
        r = _digits(buf, q, end)
        if r == q:
            return -1
        q = r
        is_int = False
    if is_int and (int_digits > 308 or (neg and int_digits == 1 and buf[first] == 48)):
        return -1
    return q


@kernel()
def _json_tokens(
    buf: U8Array,
    poff: I64Array,
    plen: I64Array,
    key: U8Array,
    nan: U8Array,
    inf: U8Array,
    out: U8Array,
) -> tuple[int, int]:
    """Copy the numbers of ``{"key": [..]}`` payloads, comma-separated, into ``out``.

    Returns ``(n, bytes written)``; ``n`` is -1 when a payload deviates or lengths differ.
    """
    w = 0
    n_common = -1
    for i in range(poff.shape[0]):
        q = poff[i]
        end = q + plen[i]
        q = _skip_ws(buf, q, end)
        if q >= end or buf[q] != 123:  # {
            return -1, 0
        q = _skip_ws(buf, q + 1, end)
        if q >= end or buf[q] != 34:  # "
            return -1, 0
        q += 1
        if not _literal(buf, q, end, key):
            return -1, 0
        q += key.shape[0]
        if q >= end or buf[q] != 34:
            return -1, 0
        q = _skip_ws(buf, q + 1, end)
        if q >= end or buf[q] != 58:  # :
            return -1, 0
        q = _skip_ws(buf, q + 1, end)
        if q >= end or buf[q] != 91:  # [
            return -1, 0
        q = _skip_ws(buf, q + 1, end)
        n = 0
        if q < end and buf[q] == 93:  # ]
            q += 1
        else:
            while True:
                r = _number_end(buf, q, end, nan, inf)
                if r < 0:
                    return -1, 0
                if w > 0:
                    out[w] = 44
                    w += 1
                for j in range(q, r):
                    out[w] = buf[j]
                    w += 1
                n += 1
                q = _skip_ws(buf, r, end)
                if q < end and buf[q] == 44:  # ,
                    q = _skip_ws(buf, q + 1, end)
                    continue
                if q < end and buf[q] == 93:
                    q += 1
                    break
                return -1, 0
        q = _skip_ws(buf, q, end)
        if q >= end or buf[q] != 125:  # }
            return -1, 0
        q = _skip_ws(buf, q + 1, end)
        if q != end:
            return -1, 0
        if n_common == -1:
            n_common = n
        elif n != n_common:
            return -1, 0
    return n_common, w


_NAN = np.frombuffer(b"NaN", np.uint8)
_INF = np.frombuffer(b"Infinity", np.uint8)


def decode_json_array(
    buf: U8Array, offset: I64Array, length: I64Array, key: str
) -> F64Array | None:
    """Numbers of ``{"key": [...]}`` JSON payloads (``key`` a plain ASCII name)."""
    if not key or not key.isascii() or '"' in key or "\\" in key:
        return None
    m = offset.shape[0]
    if m == 0:
        return np.empty((0, 0))
    out = np.empty(int(length.sum()) + m, np.uint8)
    n, w = _json_tokens(buf, offset, length, np.frombuffer(key.encode(), np.uint8), _NAN, _INF, out)
    if n < 0:
        return None
    if n == 0:
        return np.empty((m, 0))
    # The tokens are validated JSON numbers; the C parser rounds correctly, as float() does.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            values = np.fromstring(out[:w].tobytes(), dtype=np.float64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    if values.shape[0] != m * n:
        return None
    return values.reshape(m, n)
