"""The recorder's own MCAP writer against ``mcap.writer.Writer`` fed the same data.

The reference is the library's writer driven message by message (``add_message`` with
the payloads of :mod:`confaudit.logs.schemas`, the obvious way to write such a log with
the library). Both files are read back with ``mcap``'s reader, CRCs validated, and compared
message for message (channel, times, sequence, data), attachment, metadata and summary
statistics; at the library's compression level the two files must be the same bytes.
"""

from __future__ import annotations

import io
import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from confaudit.logs import write as write_module
from confaudit.logs._writekernels import MESSAGE_HEAD
from confaudit.logs.mcapwriter import LIBRARY_LEVEL, ChunkedWriter, MessageBlock
from confaudit.logs.schemas import Encoding, channel_encoding
from confaudit.logs.write import (
    ATTACHMENT_MEDIA_TYPE,
    ATTACHMENT_NAME,
    CHUNK_LIMIT,
    LIBRARY,
    TOPICS,
    channel_metadata,
    sample_times,
    write_arrays,
    write_log,
)
from confaudit.maths.simulate import simulate_blocks
from confaudit.model.file import bundled_model_path, dumps_model, load_model

T0 = 1_700_000_000_000_000_123


def _ks() -> Any:
    return load_model(bundled_model_path("three-tank-KS"))


def library_log(
    signals: dict[str, np.ndarray],
    encoding: Encoding,
    *,
    sample_time: float,
    model_toml: bytes | None,
    metadata: dict[str, str],
    block: int = 1000,
    model: Any = None,
) -> bytes:
    """The pinned layout written with ``mcap.writer.Writer.add_message``, one message at a time."""
    enc = channel_encoding(encoding)
    present = [(t, a) for t, a in TOPICS if a in signals]
    widths = [signals[a].shape[1] for _, a in present]
    payload_bound = 9 + 22 + enc.max_payload(max(widths))
    schema_bound = 9 + 64 + len(enc.schema_name) + len(enc.schema_data)
    buf = io.BytesIO()
    writer = Writer(
        buf,
        chunk_size=CHUNK_LIMIT - max(payload_bound, schema_bound),
        compression=CompressionType.ZSTD,
        enable_crcs=True,
        enable_data_crcs=True,
    )
    writer.start(profile=enc.profile, library=LIBRARY)
    sid = writer.register_schema(enc.schema_name, enc.schema_encoding, enc.schema_data)
    channels = [
        writer.register_channel(
            t, enc.message_encoding, sid, channel_metadata(a, signals[a].shape[1], model)
        )
        for t, a in present
    ]
    if model_toml is not None:
        writer.add_attachment(T0, T0, ATTACHMENT_NAME, ATTACHMENT_MEDIA_TYPE, model_toml)
    n = signals["y"].shape[0]
    for start in range(0, n, block):
        arrays = [signals[a][start : start + block] for _, a in present]
        count = arrays[0].shape[0]
        times = sample_times(start, count, sample_time, T0).tolist()
        payloads = iter(enc.encode_interleaved(arrays))
        for i in range(count):
            for ch in channels:
                writer.add_message(ch, times[i], next(payloads), times[i], start + i)
    writer.add_metadata("confaudit", metadata)
    writer.finish()  # type: ignore[no-untyped-call]
    return buf.getvalue()


def content(data: bytes) -> dict[str, Any]:
    """What the mcap reader finds, CRCs checked: messages, attachments, metadata, statistics."""
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None
    stats = summary.statistics
    return {
        "messages": [
            (ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ],
        "attachments": [
            (a.name, a.media_type, a.log_time, a.data) for a in reader.iter_attachments()
        ],
        "metadata": [(m.name, m.metadata) for m in reader.iter_metadata()],
        "statistics": (
            stats.message_count,
            stats.schema_count,
            stats.channel_count,
            stats.attachment_count,
            stats.metadata_count,
            stats.chunk_count,
            stats.message_start_time,
            stats.message_end_time,
            dict(stats.channel_message_counts),
        ),
        "chunks": [
            (c.message_start_time, c.message_end_time, c.uncompressed_size)
            for c in summary.chunk_indexes
        ],
    }


def _metadata(data: bytes) -> dict[str, str]:
    (meta,) = list(make_reader(io.BytesIO(data)).iter_metadata())
    return dict(meta.metadata)


@pytest.fixture
def library_level(monkeypatch: pytest.MonkeyPatch) -> None:
    """The recorder compressing at the library's level: then the bytes must agree too."""
    monkeypatch.setattr(write_module, "ZSTD_LEVEL", LIBRARY_LEVEL)


@pytest.mark.parametrize("level", ["recorder", "library"])
@pytest.mark.parametrize("encoding", list(Encoding))
def test_recorded_log_is_the_library_writers_log(
    encoding: Encoding, level: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    if level == "library":
        monkeypatch.setattr(write_module, "ZSTD_LEVEL", LIBRARY_LEVEL)
    model = _ks()
    steps = 4000 if encoding is not Encoding.JSON else 1500
    blocks = list(simulate_blocks(model, steps, 3, block_size=1024))
    ours = io.BytesIO()
    write_log(ours, model, blocks, steps=steps, seed=3, encoding=encoding, t0_ns=T0)
    signals = {a: np.concatenate([getattr(b, a) for b in blocks]) for _, a in TOPICS}
    ref = library_log(
        signals,
        encoding,
        sample_time=model.sample_time,
        model_toml=dumps_model(model).encode(),
        metadata=_metadata(ours.getvalue()),
        model=model,
        block=700,  # another block size than ours: chunks do not depend on it
    )
    got, want = content(ours.getvalue()), content(ref)
    assert len(got["chunks"]) > 2
    assert got == want
    assert (ours.getvalue() == ref) is (level == "library")


def test_interrupted_and_empty_recordings_are_the_library_writers(library_level: None) -> None:
    model = _ks()
    blocks = list(simulate_blocks(model, 3000, 5, block_size=512))
    for stop_after in (0, 2):
        polls = iter(range(10))
        ours = io.BytesIO()
        result = write_log(
            ours,
            model,
            blocks,
            steps=3000,
            seed=5,
            t0_ns=T0,
            should_stop=lambda n=stop_after, p=polls: next(p) >= n,
        )
        assert result.interrupted and result.samples == 512 * stop_after
        signals = {
            a: np.concatenate([getattr(b, a) for b in blocks])[: result.samples] for _, a in TOPICS
        }
        ref = library_log(
            signals,
            Encoding.PROTOBUF,
            sample_time=model.sample_time,
            model_toml=dumps_model(model).encode(),
            metadata=_metadata(ours.getvalue()),
            model=model,
        )
        assert content(ours.getvalue()) == content(ref)
        assert ours.getvalue() == ref


@pytest.mark.parametrize("encoding", [Encoding.PROTOBUF, Encoding.ROS2])
def test_imported_arrays_with_gaps_are_the_library_writers(
    encoding: Encoding, library_level: None
) -> None:
    rng = np.random.default_rng(11)
    n = 5000
    y = rng.standard_normal((n, 3))
    y[100:140] = np.nan
    u = rng.standard_normal((n, 1))
    ours = io.BytesIO()
    write_arrays(ours, {"y": y, "u": u}, sample_time=0.01, t0_ns=T0, encoding=encoding)
    ref = library_log(
        {"y": y, "u": u},
        encoding,
        sample_time=0.01,
        model_toml=None,
        metadata=_metadata(ours.getvalue()),
    )
    assert content(ours.getvalue()) == content(ref)
    assert ours.getvalue() == ref


@settings(max_examples=25, deadline=None)
@given(
    sizes=st.lists(st.integers(0, 700), min_size=1, max_size=300),
    cuts=st.lists(st.integers(1, 300), max_size=6),
    chunk_size=st.integers(1, 3000),
)
def test_chunks_close_where_the_library_closes_them(
    sizes: list[int], cuts: list[int], chunk_size: int
) -> None:
    """Random payload sizes, any chunk size, blocks cut anywhere: the same bytes."""
    rng = np.random.default_rng(len(sizes))
    payloads = [rng.integers(0, 256, s, dtype=np.uint8).tobytes() for s in sizes]
    channels = [1 + int(c) for c in rng.integers(0, 3, len(sizes))]
    times = np.sort(rng.integers(0, 10**12, len(sizes))).astype(np.uint64)
    lib_buf, our_buf = io.BytesIO(), io.BytesIO()
    lib = Writer(lib_buf, chunk_size=chunk_size, enable_data_crcs=True)
    lib.start(profile="p", library="l")
    ours = ChunkedWriter(our_buf, chunk_size=chunk_size, profile="p", library="l")
    for w in (lib, ours):
        sid = w.register_schema("s", "", b"")
        for t in ("/a", "/b", "/c"):
            w.register_channel(t, "raw", sid)
    for i, p in enumerate(payloads):
        lib.add_message(channels[i], int(times[i]), p, int(times[i]), i)
    edges = sorted({0, len(sizes), *(c for c in cuts if c < len(sizes))})
    for a, b in itertools.pairwise(edges):
        records = b"".join(
            bytes([5])
            + (22 + len(payloads[i])).to_bytes(8, "little")
            + channels[i].to_bytes(2, "little")
            + i.to_bytes(4, "little")
            + int(times[i]).to_bytes(8, "little") * 2
            + payloads[i]
            for i in range(a, b)
        )
        ours.add_messages(
            MessageBlock(
                np.frombuffer(records, np.uint8),
                np.array([MESSAGE_HEAD + len(payloads[i]) for i in range(a, b)], np.int64),
                np.array(channels[a:b], np.int64),
                times[a:b],
            )
        )
    for w in (lib, ours):
        w.add_metadata("m", {"k": "v"})
    lib.finish()  # type: ignore[no-untyped-call]
    ours.finish()
    assert content(our_buf.getvalue()) == content(lib_buf.getvalue())
    assert our_buf.getvalue() == lib_buf.getvalue()
