"""Damaged logs: cut at many points, bytes flipped in chunks, garbage; never a traceback.

The property checked on every damaged file: the reader either refuses it with a
LogError or returns only true samples (each recovered grid point holds exactly the value
written for that sample), every chunk not hit by the damage is recovered, and the damage
is reported.
"""

from __future__ import annotations

import contextlib
import functools
import io

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import ChunkIndex

from confaudit.errors import LogError
from confaudit.logs import records as rec
from confaudit.logs.read import LogData, read_log_bytes
from confaudit.logs.records import MAGIC
from readlog_fixtures import T0_NS, TS, chunk_samples, log_bytes, signals

N = 160
TS_NS = TS * 1e9


@functools.cache
def _base(encoding: str = "protobuf", crcs: bool = True) -> tuple[bytes, dict[str, np.ndarray]]:
    sig = signals(N, seed=21)
    return log_bytes(sig, encoding=encoding, chunk_size=1500, crcs=crcs), sig  # type: ignore[arg-type]


@functools.cache
def _chunks(encoding: str = "protobuf") -> list[tuple[int, int, set[int]]]:
    return chunk_samples(_base(encoding)[0])


def _read(raw: bytes) -> LogData | None:
    try:
        return read_log_bytes(raw)
    except LogError as exc:
        assert "\n" not in str(exc)  # noqa: PT017 (any input; only the error type is fixed)
        return None


def _true_subset(d: LogData, sig: dict[str, np.ndarray]) -> set[int]:
    """Assert every recovered sample is a true one; return the true indices recovered."""
    shift = round((d.t0_ns - T0_NS) / TS_NS)
    assert d.t0_ns == T0_NS + round(shift * TS_NS)
    assert d.sample_time == TS
    k = np.flatnonzero(d.usable)
    true_k = k + shift
    assert true_k.min() >= 0
    assert true_k.max() < N
    assert np.array_equal(d.y[k], sig["/plant/y"][true_k])
    for got, topic in ((d.xc, "/controller/xc"), (d.u, "/plant/u")):
        if got is not None:
            rows = np.flatnonzero(np.isfinite(got).all(axis=1))
            assert np.array_equal(got[rows], sig[topic][rows + shift])
    return set(true_k.tolist())


def _check_cut(cut: int) -> None:
    raw, sig = _base()
    d = _read(raw[:cut])
    before = set().union(*(ks for off, ln, ks in _chunks() if off + ln <= cut))
    if d is None:
        assert not before, f"cut at {cut}: LogError although chunks were complete"
        return
    got = _true_subset(d, sig)
    assert before <= got
    if cut < len(raw):
        assert d.damage.damaged
        assert d.damage.truncated
        assert d.damage.chunks_total is None
        assert not d.damage.summary_intact


def test_cut_at_every_chunk_boundary_and_between() -> None:
    raw, _ = _base()
    points = {0, 1, 7, 8, 9, 30, len(raw) - 1, len(raw)}
    for off, ln, _ in _chunks():
        points |= {
            off - 1,
            off,
            off + 1,
            off + 9,
            off + ln // 2,
            off + ln - 1,
            off + ln,
            off + ln + 1,
        }
    points |= set(range(0, len(raw), 211))
    for cut in sorted(p for p in points if 0 <= p <= len(raw)):
        _check_cut(cut)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_cut_anywhere(data: st.DataObject) -> None:
    raw, _ = _base()
    _check_cut(data.draw(st.integers(0, len(raw))))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_flipped_bytes_inside_chunks(data: st.DataObject) -> None:
    """Bytes changed inside chunk records (payload, header, length fields alike).

    With the summary the chunk index guides re-synchronisation; without it (the file cut
    right after the last chunk) chunk headers are searched for.
    """
    encoding = data.draw(st.sampled_from(["protobuf", "ros2", "json"]))
    keep_summary = data.draw(st.booleans())
    raw, sig = _base(encoding)
    chunks = _chunks(encoding)
    buf = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 3))):
        off, ln, _ = chunks[data.draw(st.integers(0, len(chunks) - 1))]
        pos = data.draw(st.integers(off, off + ln - 1))
        buf[pos] ^= data.draw(st.integers(1, 255))
    changed = np.flatnonzero(np.frombuffer(buf, np.uint8) != np.frombuffer(raw, np.uint8))
    hit = {j for j, (off, ln, _) in enumerate(chunks) for p in changed if off <= p < off + ln}
    if not keep_summary:
        del buf[chunks[-1][0] + chunks[-1][1] :]
    d = _read(bytes(buf))
    untouched = set().union(*(ks for j, (_, _, ks) in enumerate(chunks) if j not in hit))
    if d is None:
        # Only when the channel definitions (first chunk) and the summary are both gone.
        assert 0 in hit
        assert not keep_summary
        return
    got = _true_subset(d, sig)
    assert untouched <= got
    lost = set(range(N)) - got
    if keep_summary:
        assert d.damage.damaged == bool(hit)
        assert not d.damage.truncated
        assert d.damage.summary_intact
        assert d.damage.chunks_total == len(chunks)
        assert d.damage.chunks_lost >= (1 if lost else 0)
        # Every lost sample is reported inside a missing range; the grid spans the log.
        assert d.samples == N
        reported = {k for a, b in d.damage.missing_ranges for k in range(a, b)}
        assert reported == lost
    else:
        assert d.damage.damaged
        assert d.damage.truncated
        assert d.damage.chunks_total is None
        reported = {k for a, b in d.damage.missing_ranges for k in range(a, b)}
        assert reported <= lost
        if lost - reported:  # only a lost head or tail can go unreported without a summary
            assert min(got) > 0 or max(got) < N - 1
        if lost - reported or reported:
            # Without the index the count of lost chunks is a lower bound: a chunk whose
            # opcode and header are both hit is only seen as unreadable bytes.
            assert d.damage.chunks_lost >= 1 or any("unreadable" in n for n in d.damage.notes)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_flipped_bytes_anywhere(data: st.DataObject) -> None:
    """Anywhere in the file (summary, footer, attachment, metadata too)."""
    raw, sig = _base()
    buf = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(buf) - 1))
        buf[pos] ^= data.draw(st.integers(1, 255))
    d = _read(bytes(buf))
    if d is not None:
        _true_subset(d, sig)
        assert d.damage.damaged == (bytes(buf) != raw)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=600), st.booleans())
def test_garbage_never_raises_anything_but_log_error(blob: bytes, with_magic: bool) -> None:
    raw = (MAGIC + blob) if with_magic else blob
    with contextlib.suppress(LogError):
        read_log_bytes(raw)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_no_crc_file_never_raises(data: st.DataObject) -> None:
    """Without CRCs damage can go undetected, but the reader still never crashes."""
    raw, _ = _base("ros2", crcs=False)
    buf = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 5))):
        pos = data.draw(st.integers(0, len(buf) - 1))
        buf[pos] ^= data.draw(st.integers(1, 255))
    cut = data.draw(st.integers(len(buf) // 2, len(buf)))
    try:
        d = read_log_bytes(bytes(buf[:cut]))
    except LogError:
        return
    assert d.y.shape[0] == d.samples


# -- exact accounting on chosen damage -----------------------------------------------------


def _corrupt_payload(raw: bytes, chunk: int) -> bytes:
    off, ln, _ = _chunks()[chunk]
    buf = bytearray(raw)
    buf[off + ln - 20] ^= 0x40  # inside the compressed records
    return bytes(buf)


@pytest.mark.parametrize("which", ["first", "middle", "last"])
def test_one_lost_chunk_is_counted_and_its_samples_reported(which: str) -> None:
    raw, sig = _base()
    chunks = _chunks()
    i = {"first": 0, "middle": len(chunks) // 2, "last": len(chunks) - 1}[which]
    d = read_log_bytes(_corrupt_payload(raw, i))
    lost = sorted(chunks[i][2])
    assert d.damage.damaged
    assert d.damage.chunks_lost == 1
    assert d.damage.chunks_total == len(chunks)
    assert d.damage.crc_failures >= 1
    assert d.t0_ns == T0_NS
    assert d.samples == N
    assert d.damage.missing_ranges == ((lost[0], lost[-1] + 1),)
    assert d.missing_samples == len(lost)
    _true_subset(d, sig)
    assert set(np.flatnonzero(d.usable).tolist()) == set(range(N)) - set(lost)


def test_truncated_file_keeps_complete_chunks() -> None:
    raw, sig = _base()
    chunks = _chunks()
    off, ln, _ = chunks[5]
    d = read_log_bytes(raw[: off + ln // 2])
    assert d.damage.truncated
    assert d.damage.chunks_total is None
    assert d.damage.chunks_lost == 1
    assert any("cut by the end of the file" in n for n in d.damage.notes)
    assert _true_subset(d, sig) == set().union(*(ks for _, _, ks in chunks[:5]))
    assert d.model_toml is not None  # the attachment precedes the chunks


@pytest.mark.parametrize("keep_summary", [True, False])
def test_damaged_length_field_resynchronises(keep_summary: bool) -> None:
    raw, sig = _base()
    chunks = _chunks()
    off, _, _ = chunks[3]
    buf = bytearray(raw)
    buf[off + 6] ^= 0x10  # a high byte of the chunk record's length
    if not keep_summary:
        buf = buf[: chunks[-1][0] + chunks[-1][1]]  # drop everything after the last chunk
    d = read_log_bytes(bytes(buf))
    assert d.damage.damaged
    # The chunk itself is intact (its CRC covers the records, not the length): recovered.
    assert _true_subset(d, sig) == set(range(N if keep_summary else max(chunks[-1][2]) + 1))


def test_mcap_library_agrees_the_fixture_is_valid() -> None:
    raw, _ = _base()
    reader = make_reader(io.BytesIO(raw))
    assert sum(1 for _ in reader.iter_messages()) == 4 * N


def test_cut_unchunked_file_keeps_every_complete_message() -> None:
    """Unchunked messages: what precedes the cut is a prefix of the log, growing with it."""
    sig = signals(60, seed=5)
    raw = log_bytes(sig, chunked=False)
    full = read_log_bytes(raw)
    assert np.array_equal(full.y, sig["/plant/y"])
    last = -1
    for cut in range(200, len(raw) + 1, 97):
        d = _read(raw[:cut])
        if d is None:
            continue
        got = sorted(_true_subset(d, sig))
        assert got == list(range(len(got)))  # a prefix
        assert got[-1] >= last
        last = got[-1]
        if cut < len(raw):
            assert d.damage.truncated
    assert last >= 55


_U64S = st.integers(0, 2**64 - 1)


@settings(max_examples=200, deadline=None)
@given(_U64S, _U64S, _U64S, _U64S, st.dictionaries(st.integers(0, 2**16 - 1), _U64S, max_size=6))
def test_chunk_index_as_the_library_writes_it(
    start: int, end: int, offset: int, length: int, offsets: dict[int, int]
) -> None:
    """A Chunk Index record written by ``mcap`` reads back field for field."""
    builder = RecordBuilder()
    ChunkIndex(
        message_start_time=start, message_end_time=end, chunk_start_offset=offset,
        chunk_length=length, message_index_offsets=offsets, message_index_length=0,
        compression="zstd", compressed_size=0, uncompressed_size=0,
    ).write(builder)  # fmt: skip
    data = b"xy" + builder.end()
    op, body_length = rec.record_header(data, 2)
    assert op == rec.OP_CHUNK_INDEX
    got = rec.read_chunk_index(data, 2 + 9, 2 + 9 + body_length)
    assert got == rec.ChunkIndexRecord(start, end, offset, length, frozenset(offsets))


def _chunk_index_by_cursor(buf: bytes, pos: int, end: int) -> rec.ChunkIndexRecord:
    """The record read field by field through the bounds-checked cursor."""
    c = rec.Cursor(buf, pos, end)
    head = [c.u64() for _ in range(4)]
    size = c.u32()
    if size % 10:
        raise rec.BadRecord
    channels = set()
    for _ in range(size // 10):
        channels.add(c.u16())
        c.u64()
    return rec.ChunkIndexRecord(*head, frozenset(channels))


@settings(max_examples=400, deadline=None)
@given(
    st.binary(min_size=32, max_size=32),
    st.one_of(st.integers(0, 9).map(lambda k: 10 * k), st.integers(0, 2**32 - 1)),
    st.binary(max_size=100),
    st.integers(0, 8),
    st.integers(0, 150),
)
def test_chunk_index_of_any_bytes(head: bytes, size: int, rest: bytes, pos: int, end: int) -> None:
    """Any bytes and bounds: the same record, or BadRecord, as the cursor's reading."""
    blob = bytes(pos) + head + size.to_bytes(4, "little") + rest
    if end % 3 == 0:
        end = len(blob)  # the bytes end with the record
    end = min(end, len(blob))
    try:
        ref: rec.ChunkIndexRecord | None = _chunk_index_by_cursor(blob, pos, end)
    except rec.BadRecord:
        ref = None
    try:
        got: rec.ChunkIndexRecord | None = rec.read_chunk_index(blob, pos, end)
    except rec.BadRecord:
        got = None
    assert got == ref
