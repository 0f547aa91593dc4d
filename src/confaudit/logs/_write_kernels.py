"""numba kernels of the MCAP writer: Message records of a block, where chunks end.

A Message record is ``opcode 0x05, length u64, channel_id u16, sequence u32, log_time
u64, publish_time u64, data`` (MCAP specification, "Message"); ``length`` counts the body
(22 bytes and the payload). :func:`fixed_records` lays out the records of a block of
samples whose payloads are a fixed prefix and the row's little-endian doubles (the
``protobuf`` and ``ros2`` layouts of docs/log-layout.md), reading the values straight from
the float64 rows; :func:`payload_records` does the same for payloads given as bytes
(``json``). :func:`chunk_ends` applies ``mcap.writer.Writer``'s rule for closing a chunk
(after the message that takes its records past ``chunk_size``), so that the chunks are
the library's, record for record.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]
U64Array = npt.NDArray[np.uint64]
F64Array = npt.NDArray[np.float64]

#: Bytes of a Message record before its payload.
MESSAGE_HEAD = 9 + 22


@kernel()
def _put(out: U8Array, pos: int, value: np.uint64, width: int) -> None:
    """``value`` as ``width`` little-endian bytes at ``out[pos]``."""
    for j in range(width):
        out[pos + j] = np.uint8((value >> np.uint64(8 * j)) & np.uint64(0xFF))


@kernel()
def _head(
    out: U8Array, pos: int, payload: int, channel: int, seq: np.uint64, time: np.uint64
) -> None:
    out[pos] = 5
    _put(out, pos + 1, np.uint64(22 + payload), 8)
    _put(out, pos + 9, np.uint64(channel), 2)
    _put(out, pos + 11, seq, 4)
    _put(out, pos + 15, time, 8)
    _put(out, pos + 23, time, 8)


#: Bytes :func:`fixed_records` may touch past the records it writes (8-byte stores).
SLACK = 16


@kernel()
def fixed_records(
    values: U64Array,
    columns: I64Array,
    widths: I64Array,
    template: U8Array,
    heads: I64Array,
    seq0: int,
    times: U64Array,
    out: U8Array,
) -> int:  # pragma: no cover - compiled; tested against the mcap writer
    """Records of every topic ``j`` of every sample ``i``, in that order, into ``out``.

    ``template`` is the records of one sample with everything but the sequence, times
    and values in place (opcodes, lengths, channel ids, payload prefixes); record ``j``
    starts at ``heads[j]`` in it and its doubles at ``heads[k + j]``. ``values`` holds
    the bits of the float64 rows of all topics side by side (topic ``j``: ``widths[j]``
    columns from ``columns[j]``). Sample ``i`` gets sequence ``seq0 + i`` and log (=
    publish) time ``times[i]``. Fields are stored 8 bytes at a time through eight
    byte-shifted ``uint64`` views of ``out`` (unaligned stores), so ``out`` needs
    :data:`SLACK` bytes beyond the records. Returns the bytes of records written.
    """
    g = template.shape[0]
    k = widths.shape[0]
    m = (out.shape[0] - 8) // 8
    views = (
        out[0 : 8 * m].view(np.uint64),
        out[1 : 1 + 8 * m].view(np.uint64),
        out[2 : 2 + 8 * m].view(np.uint64),
        out[3 : 3 + 8 * m].view(np.uint64),
        out[4 : 4 + 8 * m].view(np.uint64),
        out[5 : 5 + 8 * m].view(np.uint64),
        out[6 : 6 + 8 * m].view(np.uint64),
        out[7 : 7 + 8 * m].view(np.uint64),
    )
    words = g // 8
    tw = template[: 8 * words].view(np.uint64)
    for i in range(values.shape[0]):
        base = i * g
        v = views[base & 7]
        b0 = base >> 3
        for w in range(words):
            v[b0 + w] = tw[w]
        for b in range(8 * words, g):
            out[base + b] = template[b]
        seq = np.uint64(seq0 + i)
        t = times[i]
        for j in range(k):
            h = base + heads[j]
            # the sequence's four upper bytes land on the log time, written next
            views[(h + 11) & 7][(h + 11) >> 3] = seq
            views[(h + 15) & 7][(h + 15) >> 3] = t
            views[(h + 23) & 7][(h + 23) >> 3] = t
            q = base + heads[k + j]
            c = columns[j]
            for w in range(widths[j]):
                p = q + 8 * w
                views[p & 7][p >> 3] = values[i, c + w]
    return int(values.shape[0] * g)


def fixed_template(prefixes: list[bytes], widths: list[int], channels: list[int]) -> bytes:
    """The records of one sample for :func:`fixed_records`: sequence, times, values zero."""
    out = b""
    for p, n, c in zip(prefixes, widths, channels, strict=True):
        body = 22 + len(p) + 8 * n
        out += b"\x05" + body.to_bytes(8, "little") + c.to_bytes(2, "little") + bytes(20)
        out += p + bytes(8 * n)
    return out


@kernel()
def payload_records(
    payloads: U8Array,
    payload_end: I64Array,
    n_topics: int,
    channels: I64Array,
    seq0: int,
    times: U64Array,
    out: U8Array,
) -> int:  # pragma: no cover - compiled; tested against the mcap writer
    """Records of payloads given as bytes: message ``m`` (sample ``m // n_topics``, topic
    ``m % n_topics``) holds ``payloads[payload_end[m-1]:payload_end[m]]``."""
    pos = 0
    start = 0
    for m in range(payload_end.shape[0]):
        i = m // n_topics
        end = payload_end[m]
        _head(out, pos, end - start, channels[m % n_topics], np.uint64(seq0 + i), times[i])
        q = pos + MESSAGE_HEAD
        for b in range(end - start):
            out[q + b] = payloads[start + b]
        pos = q + end - start
        start = end
    return pos


@kernel()
def chunk_ends(sizes: I64Array, count: int, chunk_size: int) -> I64Array:
    """Indices ``m`` after which a chunk closes, for records of ``sizes`` appended to a
    chunk already holding ``count`` bytes: ``mcap.writer.Writer`` closes it as soon as
    it holds more than ``chunk_size`` bytes after a message. The last entry is the
    chunk's byte count after the last message (the still-open chunk)."""
    ends = np.empty(sizes.shape[0] + 1, np.int64)
    n = 0
    for m in range(sizes.shape[0]):
        count += sizes[m]
        if count > chunk_size:
            ends[n] = m
            n += 1
            count = 0
    ends[n] = count
    return ends[: n + 1]


@kernel()
def message_indexes(
    channels: I64Array, times: U64Array, offsets: I64Array, out: U8Array
) -> tuple[I64Array, I64Array]:  # pragma: no cover - compiled; tested against the mcap writer
    """The Message Index records of one chunk into ``out`` (``15 * channels + 16 *
    messages`` bytes at most): ``opcode 0x07, length u64, channel_id u16, records_length
    u32, (log_time u64, offset u64) per message``, one record per channel in the order of
    its first message, entries in message order. Returns the channel ids and the end of
    each record in ``out``."""
    n = channels.shape[0]
    ids = np.empty(n, np.int64)
    counts = np.zeros(n, np.int64)
    slot = np.full(65536, -1, np.int64)
    k = 0
    for m in range(n):
        c = channels[m]
        if slot[c] < 0:
            slot[c] = k
            ids[k] = c
            k += 1
        counts[slot[c]] += 1
    ends = np.empty(k, np.int64)
    fill = np.empty(k, np.int64)
    pos = 0
    for j in range(k):
        body = 16 * counts[j]
        out[pos] = 7
        _put(out, pos + 1, np.uint64(6 + body), 8)
        _put(out, pos + 9, np.uint64(ids[j]), 2)
        _put(out, pos + 11, np.uint64(body), 4)
        fill[j] = pos + 15
        pos += 15 + body
        ends[j] = pos
    for m in range(n):
        j = slot[channels[m]]
        _put(out, fill[j], times[m], 8)
        _put(out, fill[j] + 8, np.uint64(offsets[m]), 8)
        fill[j] += 16
    return ids[:k], ends
