"""The numba parsers against the library decoders, payload by payload.

For any payload the fast path either declines (None) or gives exactly the library's
numbers; on the layouts the recorder writes it never declines.
"""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.records import Schema
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from confaudit.logs import _place_kernels as pk
from confaudit.logs import fastpath
from confaudit.logs.fields import DECODE_ERRORS
from readlog_fixtures import FLOAT64_MULTIARRAY, proto_class

VECTOR = proto_class()
NAME = "std_msgs/msg/Float64MultiArray"
CDR_ENCODE = serialize_dynamic(NAME, FLOAT64_MULTIARRAY)[NAME]
CDR_DECODE = DecoderFactory().decoder_for(
    "cdr", Schema(id=1, name=NAME, encoding="ros2msg", data=FLOAT64_MULTIARRAY.encode())
)

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
vectors = st.integers(0, 5).flatmap(
    lambda n: st.lists(st.lists(floats, min_size=n, max_size=n), min_size=1, max_size=6)
)


def _pack(payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Payloads laid end to end behind a 3-byte prefix, as in a chunk buffer."""
    buf = b"xyz" + b"".join(payloads)
    lengths = np.array([len(p) for p in payloads], np.int64)
    offsets = 3 + np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    return np.frombuffer(buf, np.uint8), offsets, lengths


def _same(fast: np.ndarray | None, rows: list[list[float]] | None) -> None:
    if rows is None:
        assert fast is None
        return
    if fast is None:
        return  # declining is always allowed
    ref = np.array(rows, dtype=np.float64).reshape(len(rows), -1 if rows and rows[0] else 0)
    assert fast.shape == ref.shape
    assert np.array_equal(fast.view(np.uint64), ref.view(np.uint64))  # bit for bit


def _library(decode: object, payloads: list[bytes], get: object) -> list[list[float]] | None:
    rows = []
    for p in payloads:
        try:
            items = list(get(decode(p)))  # type: ignore[operator]
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in items):
                return None
            rows.append([float(x) for x in items])
        except DECODE_ERRORS:
            return None
    if len({len(r) for r in rows}) > 1:
        return None
    return rows


@settings(max_examples=200, deadline=None)
@given(vectors)
def test_protobuf_layout_exact(rows: list[list[float]]) -> None:
    payloads = [VECTOR(data=r).SerializeToString() for r in rows]
    got = fastpath.decode_protobuf_packed(*_pack(payloads), 1)
    assert got is not None
    _same(got, rows)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=40), min_size=1, max_size=4))
def test_protobuf_arbitrary_bytes(payloads: list[bytes]) -> None:
    ref = _library(VECTOR.FromString, payloads, lambda m: list(m.data))
    _same(fastpath.decode_protobuf_packed(*_pack(payloads), 1), ref)


@settings(max_examples=200, deadline=None)
@given(vectors)
def test_cdr_layout_exact(rows: list[list[float]]) -> None:
    payloads = [CDR_ENCODE({"layout": {"dim": [], "data_offset": 0}, "data": r}) for r in rows]
    got = fastpath.decode_cdr_float64_multiarray(*_pack(payloads))
    assert got is not None
    _same(got, rows)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=48), min_size=1, max_size=4), st.booleans())
def test_cdr_arbitrary_bytes(payloads: list[bytes], with_header: bool) -> None:
    if with_header:  # mostly well-formed prefixes, to reach the interesting branches
        payloads = [b"\x00\x01\x00\x00\x00\x00\x00\x00" + p for p in payloads]
    ref = _library(CDR_DECODE, payloads, lambda m: m.data)
    _same(fastpath.decode_cdr_float64_multiarray(*_pack(payloads)), ref)


@settings(max_examples=200, deadline=None)
@given(vectors)
def test_json_layout_exact(rows: list[list[float]]) -> None:
    payloads = [json.dumps({"data": r}).encode() for r in rows]
    got = fastpath.decode_json_array(*_pack(payloads), "data")
    assert got is not None
    _same(got, [json.loads(p)["data"] for p in payloads])  # JSON keeps no NaN sign
    assert np.array_equal(got, np.array(rows).reshape(got.shape), equal_nan=True)


json_alphabet = st.sampled_from(
    [
        '{"data": [',
        "]}",
        ",",
        " ",
        "-",
        "0",
        "1",
        "9",
        ".",
        "e",
        "E",
        "+",
        "NaN",
        "Infinity",
        "-Infinity",
        "\n",
        "[",
        "]",
        "{",
        "}",
        '"',
        "data",
        ":",
        "true",
        "00",
        "1e400",
        "-0",
    ]
)
json_text = st.lists(json_alphabet, max_size=14).map("".join)


@settings(max_examples=400, deadline=None)
@given(
    st.lists(
        st.one_of(json_text, json_text.map(lambda t: '{"data": [' + t + "]}")),
        min_size=1,
        max_size=3,
    )
)
def test_json_arbitrary_text(texts: list[str]) -> None:
    payloads = [t.encode() for t in texts]

    def get(doc: object) -> list[object]:
        if not isinstance(doc, dict) or "data" not in doc:
            raise ValueError
        value = doc["data"]
        return value if isinstance(value, list) else [value]

    ref = _library(json.loads, payloads, get)
    got = fastpath.decode_json_array(*_pack(payloads), "data")
    _same(got, ref)


def test_json_declines_what_the_library_reads_differently() -> None:
    """``-0`` is int 0 (+0.0) for Python's json; huge ints overflow float() there."""
    for text in ('{"data": [-0]}', '{"data": [' + "9" * 400 + "]}"):
        assert fastpath.decode_json_array(*_pack([text.encode()]), "data") is None
    got = fastpath.decode_json_array(*_pack([b'{"data": [-0.0, 1e400, NaN]}']), "data")
    assert got is not None
    assert math.copysign(1.0, got[0, 0]) == -1.0
    assert got[0, 1] == math.inf
    assert math.isnan(got[0, 2])


def test_scan_records_frames_and_rejects() -> None:
    def record(op: int, body: bytes) -> bytes:
        return bytes([op]) + len(body).to_bytes(8, "little") + body

    msg = (7).to_bytes(2, "little") + (3).to_bytes(4, "little") + (10**18).to_bytes(8, "little")
    msg += (5).to_bytes(8, "little") + b"payload"
    buf = record(4, b"chan") + record(5, msg) + record(0x80, b"??") + record(5, msg)
    table = fastpath.scan_records(np.frombuffer(buf, np.uint8))
    assert table.status == fastpath.SCAN_OK
    assert table.channel.tolist() == [7, 7]
    assert table.log_time.tolist() == [10**18] * 2
    assert table.length.tolist() == [7, 7]
    assert bytes(buf[table.offset[0] : table.offset[0] + 7]) == b"payload"
    assert table.other.tolist() == [[4, 9, 4]]
    for bad, status in (
        (buf[:-1], fastpath.SCAN_BAD_LENGTH),
        (buf + b"\x05\x00", fastpath.SCAN_CUT_HEADER),
        (record(5, b"short"), fastpath.SCAN_SHORT_MESSAGE),
    ):
        assert fastpath.scan_records(np.frombuffer(bad, np.uint8)).status == status


def _reference_scan(buf: bytes) -> tuple[int, list[tuple[int, int, int, int]], list[list[int]]]:
    """A plain Python framing of MCAP records: ``(status, messages, other)``."""
    pos, msgs, other = 0, [], []
    while pos < len(buf):
        if len(buf) - pos < 9:
            return fastpath.SCAN_CUT_HEADER, [], []
        op, length = buf[pos], int.from_bytes(buf[pos + 1 : pos + 9], "little")
        body = pos + 9
        if length > len(buf) - body:
            return fastpath.SCAN_BAD_LENGTH, [], []
        if op == 5:
            if length < 22:
                return fastpath.SCAN_SHORT_MESSAGE, [], []
            chan = int.from_bytes(buf[body : body + 2], "little")
            logt = int.from_bytes(buf[body + 6 : body + 14], "little")
            msgs.append((chan, logt, body + 22, length - 22))
        elif op in (3, 4):
            other.append([op, body, length])
        pos = body + length
    return fastpath.SCAN_OK, msgs, other


_RECORD = st.one_of(
    st.tuples(st.just(5), st.integers(0, 2**16 - 1), st.integers(0, 2**62), st.binary(max_size=40)),
    st.tuples(st.sampled_from([3, 4, 6, 0x80]), st.just(0), st.just(0), st.binary(max_size=12)),
)


@settings(max_examples=150, derandomize=True, database=None, deadline=None)
@given(st.lists(_RECORD, max_size=200), st.integers(0, 60))
def test_scan_records_is_a_plain_framing(
    records: list[tuple[int, int, int, bytes]], cut: int
) -> None:
    """One pass with room for every message, and for more Schema/Channel records than its
    first guess (64) when a chunk holds them: the same table as a plain framing, also of a
    buffer cut short."""
    buf = b""
    for op, chan, logt, body in records:
        if op == 5:
            body = (
                chan.to_bytes(2, "little") + bytes(4) + logt.to_bytes(8, "little") + bytes(8) + body
            )
        buf += bytes([op]) + len(body).to_bytes(8, "little") + body
    for data in (buf, buf[: max(0, len(buf) - cut)]):
        status, msgs, other = _reference_scan(data)
        table = fastpath.scan_records(np.frombuffer(data, np.uint8))
        assert table.status == status
        got = list(zip(table.channel, table.log_time, table.offset, table.length, strict=True))
        assert [tuple(int(v) for v in m) for m in got] == msgs
        assert table.other.tolist() == other


def test_scan_records_with_many_schema_and_channel_records() -> None:
    buf = b"".join(bytes([4]) + (3).to_bytes(8, "little") + b"abc" for _ in range(500))
    table = fastpath.scan_records(np.frombuffer(buf, np.uint8))
    assert table.status == fastpath.SCAN_OK and table.other.shape == (500, 3)
    assert table.other[-1].tolist() == [4, 499 * 12 + 9, 3]


def _varint(value: int, extra: int = 0) -> bytes:
    """``value`` as a protobuf varint, padded with ``extra`` redundant bytes (which
    protobuf parsers accept: a length need not be minimally encoded)."""
    out = bytearray()
    while True:
        b, value = value & 0x7F, value >> 7
        if value == 0 and extra == 0:
            out.append(b)
            return bytes(out)
        out.append(b | 0x80)
        if value == 0:
            extra -= 1


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from([10, 10, 10, 18]),
    st.integers(0, 40),
    st.integers(0, 2),
    st.integers(-9, 9),
    st.binary(max_size=3),
)
def test_protobuf_doubles_is_the_plain_parse(
    tag: int, size: int, extra: int, slack: int, tail: bytes
) -> None:
    """The one-byte-length shortcut gives the varint loop's answer, canonical or not: the
    answer known from how the payload was built (the tag asked for, a length of at most
    five varint bytes that is a whole number of doubles and the rest of the payload)."""
    length = _varint(size, extra)
    rest = bytes(max(0, size + slack)) + tail
    payload = b"\x0a" + length + rest
    buf = np.frombuffer(b"pad" + payload, np.uint8)
    got = fastpath.protobuf_doubles(buf, 3, len(payload), tag)
    valid = tag == 0x0A and len(length) <= 5 and size % 8 == 0 and len(rest) == size
    assert got == ((3 + 1 + len(length), size // 8) if valid else (-1, -1))


def _place(payloads: list[tuple[int, bytes]], widths: list[int]) -> tuple[object, ...]:
    """place_block on one block of ``(channel, payload)`` messages, one per 1 ms; what it
    returns and every array it writes."""
    buf, off, length = _pack([p for _, p in payloads])
    n = len(payloads)
    chan = np.array([c for c, _ in payloads], np.int64)
    logt = np.arange(n, dtype=np.int64) * 1_000_000
    role_of = np.full(1 << 16, -3, np.int64)
    role_of[[1, 2, 3]] = [0, 1, -1]
    r = len(widths)
    cap = samples = n + 1
    values = np.full((cap, sum(widths)), np.nan)
    state = np.zeros((r, pk.STATE_COLUMNS), np.int64)
    state[:, pk.LAST_K] = state[:, pk.FRONTIER] = -1
    sp_state = np.zeros(pk.SP_STATE, np.int64)
    sp_state[pk.SP_LO] = sp_state[pk.SP_HI] = -1
    out = {
        "values": values,
        "filled": np.zeros((cap, r), bool),
        "bad": np.zeros((cap, r), bool),
        "state": state,
        "sp_prev": np.zeros(1, np.int64),
        "sp_values": np.zeros(pk.SPACINGS, np.int64),
        "sp_counts": np.zeros(pk.SPACINGS, np.int64),
        "sp_state": sp_state,
        "sp_head": np.zeros(64, np.int64),
        "chan_counts": np.zeros(1 << 16, np.int64),
        "jitter_sum": np.zeros(72, np.int64),
        "jitter_max": np.zeros(1),
    }
    status = pk.place_block(
        buf, chan, logt, off, length, role_of,
        np.array([pk.PROTOBUF] * r, np.int64), np.array([10] * r, np.int64),
        np.array(widths, np.int64), np.concatenate(([0], np.cumsum(widths)[:-1])).astype(np.int64),
        0, 1e6, samples, 0, cap,
        values, values.view(np.uint8).reshape(cap, -1), out["filled"], out["bad"], state,
        out["sp_prev"], out["sp_values"], out["sp_counts"], sp_state, out["sp_head"],
        out["chan_counts"], 1, out["jitter_sum"], out["jitter_max"],
    )  # fmt: skip
    return (status, *(np.array(v).tobytes() for v in out.values()))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from([1, 2, 3]), st.booleans(), st.lists(floats, min_size=3)),
        min_size=1,
        max_size=30,
    )
)
def test_place_block_shortcut_and_general_layout_agree(
    messages: list[tuple[int, bool, list[float]]],
) -> None:
    """A block placed through the one-byte-length shortcut equals the same block with
    every length padded (each payload parsed by the general layout check), to the bit;
    wrong widths decline either way."""
    widths = [2, 3]
    canonical, padded = [], []
    for channel, wide, row in messages:
        w = widths[channel - 1] if channel < 3 else 1
        data = np.array(row[: w + 1 if wide else w], np.float64).tobytes()
        canonical.append((channel, b"\x0a" + _varint(len(data)) + data))
        padded.append((channel, b"\x0a" + _varint(len(data), 1) + data))
    assert _place(canonical, widths) == _place(padded, widths)
