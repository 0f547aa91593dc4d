"""Fuzz: the MCAP reader against record-level mutations of real chunks.

A real log (written by the ``mcap`` library, small chunks) is taken apart: one chunk is
decompressed, its records (schemas, channels, messages) are mutated the way a hostile or
broken writer would (opcodes, lengths, channel ids, log times, truncation, duplication,
reordering, junk), re-encoded into a chunk that validates (or, sometimes, with a wrong
CRC, size or compression), and put back. Cuts and bit flips of whole files are in
test_read_damage.py. The contract, whatever the mutation:

* the reader returns a result or raises one one-line :class:`LogError`, nothing else, and
  within a time limit;
* every sample of an untouched chunk is recovered with its true values, unless the
  mutated chunk itself claims that grid point (a forged log time);
* a refusal happens only when the mutated chunk held the channel definitions and no
  summary is left to give them.
"""

from __future__ import annotations

import functools
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import zstandard

from confaudit.errors import LogError
from confaudit.logs.read import LogData, read_log_bytes
from hostile_fixtures import case_deadline, cases, rng
from readlog_fixtures import T0_NS, TS, log_bytes, signals

N = 120
TS_NS = round(TS * 1e9)
OP_CHUNK, OP_MESSAGE, OP_SCHEMA, OP_CHANNEL = 0x06, 0x05, 0x03, 0x04


@dataclass
class Chunk:
    offset: int
    length: int  # of the whole record, opcode and length field included
    start_time: int
    end_time: int
    compression: str
    records: list[tuple[int, bytes]]  # (opcode, body)


def _u64(b: bytes, i: int) -> int:
    return int(struct.unpack_from("<Q", b, i)[0])


def parse_records(raw: bytes) -> list[tuple[int, bytes]]:
    out, i = [], 0
    while i + 9 <= len(raw):
        op, n = raw[i], _u64(raw, i + 1)
        out.append((op, raw[i + 9 : i + 9 + n]))
        i += 9 + n
    return out


def chunks_of(raw: bytes) -> list[Chunk]:
    """Every chunk of the data section, walked from the magic."""
    found, i = [], 8
    while i + 9 <= len(raw):
        op, n = raw[i], _u64(raw, i + 1)
        if op == 0x0F:  # Data End
            break
        if op == OP_CHUNK:
            body = raw[i + 9 : i + 9 + n]
            start, end, usize = struct.unpack_from("<QQQ", body, 0)
            clen = struct.unpack_from("<I", body, 28)[0]
            comp = body[32 : 32 + clen].decode()
            rlen = _u64(body, 32 + clen)
            data = body[40 + clen : 40 + clen + rlen]
            plain = (
                zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
                if comp == "zstd"
                else data
            )
            found.append(Chunk(i, 9 + n, start, end, comp, parse_records(plain)))
        i += 9 + n
    return found


def encode_records(records: list[tuple[int, bytes]]) -> bytes:
    return b"".join(bytes([op]) + struct.pack("<Q", len(body)) + body for op, body in records)


def encode_chunk(c: Chunk, plain: bytes, how: dict[str, object]) -> bytes:
    """A Chunk record holding ``plain`` (valid, unless ``how`` asks for a wrong field)."""
    comp = str(how.get("compression", c.compression))
    data = zstandard.ZstdCompressor().compress(plain) if c.compression == "zstd" else plain
    crc = zlib.crc32(plain)
    crc = {"ok": crc, "zero": 0, "wrong": crc ^ 0x5A5A}[str(how.get("crc", "ok"))]
    usize = len(plain) + int(how.get("size_delta", 0))  # type: ignore[call-overload]
    body = (
        struct.pack("<QQQI", c.start_time, c.end_time, max(usize, 0), crc)
        + struct.pack("<I", len(comp))
        + comp.encode()
        + struct.pack("<Q", len(data))
        + data
    )
    return bytes([OP_CHUNK]) + struct.pack("<Q", len(body)) + body


@functools.cache
def base(compression: str) -> tuple[bytes, dict[str, np.ndarray], tuple[Chunk, ...]]:
    sig = signals(N, seed=15)
    raw = log_bytes(sig, chunk_size=1200, compression=compression)
    return raw, sig, tuple(chunks_of(raw))


def grid_points(records: list[tuple[int, bytes]], y_channels: set[int]) -> set[int]:
    """Grid points that the message records of a (mutated) chunk could claim."""
    out = set()
    for op, body in records:
        if op == OP_MESSAGE and len(body) >= 22:
            channel = struct.unpack_from("<H", body, 0)[0]
            t = _u64(body, 6)
            if channel in y_channels or not y_channels:
                out.add(round((t - T0_NS) / TS_NS))
    return out


# -- the mutations: each takes the records and a generator, returns the new records ---------

Mutation = Callable[[list[tuple[int, bytes]], np.random.Generator], list[tuple[int, bytes]]]


def _one(g: np.random.Generator, values: list[int]) -> int:
    return values[int(g.integers(0, len(values)))]


def _pick(recs: list[tuple[int, bytes]], g: np.random.Generator, op: int | None = None) -> int:
    idx = [i for i, (o, _) in enumerate(recs) if op is None or o == op] or list(range(len(recs)))
    return int(g.choice(idx))


def m_opcode(recs, g):  # type: ignore[no-untyped-def]
    i = _pick(recs, g)
    recs[i] = (int(g.integers(0, 256)), recs[i][1])
    return recs


def m_message_field(recs, g):  # type: ignore[no-untyped-def]
    i = _pick(recs, g, OP_MESSAGE)
    body = bytearray(recs[i][1])
    field = g.choice(["channel", "log_time", "sequence", "payload"])
    if field == "channel" and len(body) >= 2:
        struct.pack_into("<H", body, 0, int(g.integers(0, 1 << 16)))
    elif field == "log_time" and len(body) >= 14:
        choices = [int(g.integers(0, 1 << 63)) * 2 + int(g.integers(0, 2)), 0, (1 << 64) - 1]
        choices.append(T0_NS + int(g.integers(-5, N + 5)) * TS_NS)
        struct.pack_into("<Q", body, 6, choices[int(g.integers(0, len(choices)))])
    elif field == "sequence" and len(body) >= 6:
        struct.pack_into("<I", body, 2, int(g.integers(0, 1 << 32)))
    elif len(body) > 22:
        j = int(g.integers(22, len(body)))
        body[j] ^= int(g.integers(1, 256))
    recs[i] = (recs[i][0], bytes(body))
    return recs


def m_string_length(recs, g):  # type: ignore[no-untyped-def]
    i = _pick(recs, g, int(g.choice([OP_SCHEMA, OP_CHANNEL])))
    body = bytearray(recs[i][1])
    if len(body) >= 8:
        at = 2 if recs[i][0] == OP_SCHEMA else 4  # the first string's u32 length
        struct.pack_into("<I", body, at, int(g.choice([0, 1, 255, 1 << 20, (1 << 32) - 1])))
    recs[i] = (recs[i][0], bytes(body))
    return recs


def m_truncate_body(recs, g):  # type: ignore[no-untyped-def]
    i = _pick(recs, g)
    body = recs[i][1]
    recs[i] = (recs[i][0], body[: int(g.integers(0, len(body) + 1))])
    return recs


def m_duplicate(recs, g):  # type: ignore[no-untyped-def]
    i = _pick(recs, g)
    recs.insert(int(g.integers(0, len(recs) + 1)), recs[i])
    return recs


def m_delete(recs, g):  # type: ignore[no-untyped-def]
    del recs[_pick(recs, g)]
    return recs


def m_swap(recs, g):  # type: ignore[no-untyped-def]
    i, j = _pick(recs, g), _pick(recs, g)
    recs[i], recs[j] = recs[j], recs[i]
    return recs


def m_junk(recs, g):  # type: ignore[no-untyped-def]
    junk = g.integers(0, 256, int(g.integers(0, 64))).astype(np.uint8).tobytes()
    recs.insert(int(g.integers(0, len(recs) + 1)), (int(g.integers(0, 256)), junk))
    return recs


MUTATIONS: tuple[Mutation, ...] = (
    m_opcode,
    m_message_field,
    m_string_length,
    m_truncate_body,
    m_duplicate,
    m_delete,
    m_swap,
    m_junk,
)


def _framing(plain: bytes, g: np.random.Generator) -> bytes:
    """Sometimes break the framing itself: a record length that lies, a cut inside."""
    what = int(g.integers(0, 4))
    if what == 0 or len(plain) < 10:
        return plain
    buf = bytearray(plain)
    if what == 1:
        struct.pack_into("<Q", buf, 1, _one(g, [0, 1, len(plain), 1 << 40, (1 << 64) - 1]))
    elif what == 2:
        del buf[int(g.integers(1, len(buf))) :]
    else:
        buf += g.integers(0, 256, int(g.integers(1, 9))).astype(np.uint8).tobytes()
    return bytes(buf)


def _read(raw: bytes) -> tuple[LogData | None, str]:
    try:
        with case_deadline(30, "read_log_bytes"):
            return read_log_bytes(raw), ""
    except LogError as exc:
        assert "\n" not in str(exc)  # noqa: PT017 (any input: only the type is fixed)
        return None, str(exc)


def _check_one(compression: str, g: np.random.Generator) -> None:
    raw, sig, chunks = base(compression)
    j = int(g.integers(0, len(chunks)))
    c = chunks[j]
    recs = list(c.records)
    done = []
    for _ in range(int(g.integers(1, 4))):
        if recs:
            mutation = MUTATIONS[int(g.integers(0, len(MUTATIONS)))]
            recs = mutation(recs, g)
            done.append(mutation.__name__)
    plain = _framing(encode_records(recs), g)
    how: dict[str, object] = {}
    if g.random() < 0.2:
        how = {
            "crc": str(g.choice(["zero", "wrong"])),
            "size_delta": int(g.choice([0, -1, 1])),
            "compression": str(g.choice([c.compression, "lz4", "xz", ""])),
        }
    new = encode_chunk(c, plain, how)
    keep_summary = len(new) == c.length and bool(g.random() < 0.7)
    buf = raw[: c.offset] + new + raw[c.offset + c.length :]
    if not keep_summary:  # offsets moved: no summary, the walk must find the chunks
        last = chunks[-1]
        shift = len(new) - c.length
        buf = buf[: last.offset + last.length + shift]
    d, why = _read(buf)
    case = f"chunk {j} by {done} ({how}, summary kept: {keep_summary})"
    if d is None:
        assert j == 0 and not keep_summary, f"{case}: the log was refused: {why}"
        return
    y_ids = {1}  # the first channel the fixture registers is /plant/y
    claimed = grid_points(parse_records(plain), y_ids) if plain else set()
    shift = round((d.t0_ns - T0_NS) / TS_NS)
    assert d.sample_time == TS
    intact = (
        set().union(*(grid_points(o.records, y_ids) for i, o in enumerate(chunks) if i != j))
        - claimed
    )
    ok = np.isfinite(d.y).all(axis=1)
    for k in sorted(intact):
        row = k - shift
        assert 0 <= row < d.samples and ok[row], f"{case}: sample {k} of an untouched chunk lost"
        assert np.array_equal(d.y[row], sig["/plant/y"][k]), f"{case}: sample {k} changed"


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_record_level_mutations_of_real_chunks(compression: str) -> None:
    g = rng(1 if compression == "zstd" else 2)
    for _ in range(cases(400)):
        _check_one(compression, g)


def test_the_fixture_has_several_chunks_and_the_walk_sees_them() -> None:
    raw, _, chunks = base("zstd")
    assert len(chunks) >= 6
    d = read_log_bytes(raw)
    assert d.samples == N and not d.damage.damaged
