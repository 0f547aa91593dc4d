"""Logs written by the recorder, read back with the ``mcap`` libraries themselves.

The independent check is the reference reader: ``mcap.reader.make_reader`` (seeking and
non-seeking), ``mcap_protobuf``'s and ``mcap_ros2``'s decoder factories, ``json`` for
the JSON channels, and CRCs recomputed here with ``zlib``.
"""

from __future__ import annotations

import hashlib
import io
import json
import shlex
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from google.protobuf import descriptor_pb2
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap.records import Chunk, DataEnd, Footer
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from confaudit.cli import main
from confaudit.errors import OutputError, RecordError
from confaudit.logs import write as write_module
from confaudit.logs.read import read_log as read_log_data
from confaudit.logs.schemas import JSON_SCHEMA, ROS2_SCHEMA_TEXT, Encoding
from confaudit.logs.write import CHUNK_LIMIT, TOPICS, write_log
from confaudit.maths.simulate import Block, simulate, simulate_blocks
from confaudit.model.file import bundled_model_path, load_model, loads_model, same_model
from confaudit.model.records import Controller, Model
from confaudit.workflows.record import record

STEPS = 5000
SEED = 7
T0 = 1_700_000_000_123_456_789
REPO = Path(__file__).resolve().parents[1]
SAMPLE_LOGS = REPO / "sample_logs"
METADATA_KEYS = {
    "tool_version",
    "seed",
    "steps",
    "samples",
    "encoding",
    "sample_time",
    "t0_ns",
    "interrupted",
    "model_sha256",
    "created_by",
}


def ks() -> Model:
    return load_model(bundled_model_path("three-tank-KS"))


class _NonSeekable(io.RawIOBase):
    """A pipe-like view of a file: ``make_reader`` must pick the non-seeking reader."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, b: Any) -> int:
        return self._fh.readinto(b)


def open_reader(fh: io.BufferedReader, *, seeking: bool, **kw: Any) -> Any:
    stream: Any = fh if seeking else io.BufferedReader(_NonSeekable(fh))
    reader = make_reader(stream, **kw)
    assert isinstance(reader, SeekingReader if seeking else NonSeekingReader)
    return reader


def decode(encoding: Encoding, decoded: Any, raw: bytes) -> list[float]:
    if encoding is Encoding.JSON:
        doc = json.loads(raw)
        assert set(doc) == {"data"}
        return [float(v) for v in doc["data"]]
    if encoding is Encoding.ROS2:
        assert list(decoded.layout.dim) == []
        assert decoded.layout.data_offset == 0
    return list(decoded.data)


def read_log(path: Path, encoding: Encoding, *, seeking: bool) -> dict[str, Any]:
    """Every message in file order: topics, times, sequences and decoded vectors."""
    with open(path, "rb") as fh:
        reader = open_reader(
            fh,
            seeking=seeking,
            validate_crcs=True,
            decoder_factories=[ProtobufDecoderFactory(), Ros2DecoderFactory()],
        )
        topics, log_t, pub_t, seq = [], [], [], []
        values: dict[str, list[list[float]]] = {t: [] for t, _ in TOPICS}
        if encoding is Encoding.JSON:
            items = ((s, c, m, None) for s, c, m in reader.iter_messages(log_time_order=False))
        else:
            items = reader.iter_decoded_messages(log_time_order=False)
        for _schema, channel, message, decoded in items:
            topics.append(channel.topic)
            log_t.append(message.log_time)
            pub_t.append(message.publish_time)
            seq.append(message.sequence)
            values[channel.topic].append(decode(encoding, decoded, message.data))
    return {
        "topics": topics,
        "log_time": np.array(log_t, dtype=np.uint64),
        "publish_time": np.array(pub_t, dtype=np.uint64),
        "sequence": np.array(seq),
        "values": {t: np.array(v) for t, v in values.items()},
    }


def expected_times(n: int, t0: int = T0, ts: float = 0.5) -> np.ndarray:
    return np.array([t0 + round(k * ts * 1e9) for k in range(n)], dtype=np.uint64)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[Encoding, Path]:
    out = tmp_path_factory.mktemp("logs")
    paths = {}
    for enc in Encoding:
        paths[enc] = out / f"ks-{enc.value}.mcap"
        result = record(ks(), paths[enc], steps=STEPS, seed=SEED, encoding=enc, t0_ns=T0)
        assert result.samples == STEPS
        assert not result.interrupted
    return paths


@pytest.fixture(scope="module")
def truth() -> Block:
    return simulate(ks(), STEPS, SEED)


@pytest.mark.parametrize("encoding", list(Encoding))
@pytest.mark.parametrize("seeking", [True, False], ids=["seeking", "non-seeking"])
def test_every_message_reads_back(
    logs: dict[Encoding, Path], truth: Block, encoding: Encoding, seeking: bool
) -> None:
    got = read_log(logs[encoding], encoding, seeking=seeking)
    # One message per sample per topic, the four topics of sample k before sample k+1.
    assert got["topics"] == [t for _ in range(STEPS) for t, _ in TOPICS]
    times = expected_times(STEPS)
    np.testing.assert_array_equal(got["log_time"], np.repeat(times, 4))
    np.testing.assert_array_equal(got["publish_time"], got["log_time"])
    np.testing.assert_array_equal(got["sequence"], np.repeat(np.arange(STEPS), 4))
    for topic, attr in TOPICS:
        # Bit for bit the simulated samples (JSON floats are repr, so exact as well).
        np.testing.assert_array_equal(got["values"][topic], getattr(truth, attr), err_msg=topic)


@pytest.mark.parametrize("encoding", list(Encoding))
def test_summary_statistics_and_indexes(logs: dict[Encoding, Path], encoding: Encoding) -> None:
    with open(logs[encoding], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        stats = summary.statistics
        assert stats.message_count == 4 * STEPS
        assert stats.channel_count == 4
        assert stats.schema_count == 1
        assert stats.attachment_count == 1
        assert stats.metadata_count == 1
        assert stats.message_start_time == T0
        assert stats.message_end_time == int(expected_times(STEPS)[-1])
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {t for t, _ in TOPICS}
        assert all(stats.channel_message_counts[c.id] == STEPS for c in by_topic.values())
        # Chunks: several, zstd, each at most 256 KiB uncompressed, each indexing all channels.
        assert stats.chunk_count == len(summary.chunk_indexes) > 1
        for ci in summary.chunk_indexes:
            assert ci.compression == "zstd"
            assert ci.uncompressed_size <= CHUNK_LIMIT
            assert set(ci.message_index_offsets) == set(summary.channels)
        # The indexes serve a seek into the middle of the log, per topic.
        k0, k1 = 1234, 3456
        t = expected_times(STEPS)
        msgs = list(
            reader.iter_messages(
                topics=["/controller/xc"], starting_at=int(t[k0]), ending_at=int(t[k1])
            )
        )
        assert [m.sequence for _, _, m in msgs] == list(range(k0, k1 + 1))


def test_schemas_and_channels_are_as_pinned(logs: dict[Encoding, Path]) -> None:
    expected = {
        Encoding.PROTOBUF: ("confaudit.Vector", "protobuf", "protobuf", ""),
        Encoding.ROS2: ("std_msgs/msg/Float64MultiArray", "ros2msg", "cdr", "ros2"),
        Encoding.JSON: ("confaudit.Vector", "jsonschema", "json", ""),
    }
    for enc, (name, schema_enc, msg_enc, profile) in expected.items():
        with open(logs[enc], "rb") as fh:
            reader = make_reader(fh)
            assert reader.get_header().profile == profile
            summary = reader.get_summary()
            (schema,) = summary.schemas.values()
            assert (schema.name, schema.encoding) == (name, schema_enc)
            assert {c.message_encoding for c in summary.channels.values()} == {msg_enc}
            assert {c.schema_id for c in summary.channels.values()} == {schema.id}
            if enc is Encoding.PROTOBUF:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                (f,) = fds.file
                assert (f.name, f.package, f.syntax) == (
                    "confaudit/vector.proto",
                    "confaudit",
                    "proto3",
                )
                (field,) = f.message_type[0].field
                assert (f.message_type[0].name, field.name, field.number) == ("Vector", "data", 1)
                assert field.type == descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
                assert field.label == descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
            elif enc is Encoding.ROS2:
                text = schema.data.decode()
                assert text == ROS2_SCHEMA_TEXT
                assert "=" * 80 + "\nMSG: std_msgs/MultiArrayLayout\n" in text
                assert "=" * 80 + "\nMSG: std_msgs/MultiArrayDimension\n" in text
            else:
                assert json.loads(schema.data) == JSON_SCHEMA
                assert schema.data == (
                    b'{"type": "object", "properties": {"data": {"type": "array", '
                    b'"items": {"type": "number"}}}, "required": ["data"]}'
                )


@pytest.mark.parametrize("seeking", [True, False], ids=["seeking", "non-seeking"])
def test_attachment_round_trips_to_the_same_model(
    logs: dict[Encoding, Path], seeking: bool
) -> None:
    with open(logs[Encoding.PROTOBUF], "rb") as fh:
        (att,) = list(open_reader(fh, seeking=seeking).iter_attachments())
    assert (att.name, att.media_type) == ("model.toml", "application/toml")
    assert att.log_time == att.create_time == T0
    assert same_model(loads_model(att.data.decode("utf-8")), ks())


@pytest.mark.parametrize("seeking", [True, False], ids=["seeking", "non-seeking"])
def test_metadata_record(logs: dict[Encoding, Path], seeking: bool) -> None:
    for enc, path in logs.items():
        with open(path, "rb") as fh:
            (meta,) = list(open_reader(fh, seeking=seeking).iter_metadata())
        with open(path, "rb") as fh:
            (att,) = list(make_reader(fh).iter_attachments())
        assert meta.name == "confaudit"
        md = meta.metadata
        assert set(md) == METADATA_KEYS
        assert md["seed"] == str(SEED)
        assert md["steps"] == md["samples"] == str(STEPS)
        assert md["encoding"] == enc.value
        assert md["sample_time"] == "0.5"
        assert md["t0_ns"] == str(T0)
        assert md["interrupted"] == "false"
        assert md["created_by"] == "confaudit record"
        assert md["tool_version"] == __import__("confaudit").__version__
        assert md["model_sha256"] == hashlib.sha256(att.data).hexdigest()


@pytest.mark.parametrize("encoding", list(Encoding))
def test_crcs_are_written_and_correct(logs: dict[Encoding, Path], encoding: Encoding) -> None:
    """Chunk, data-section and summary CRCs, recomputed here with zlib."""
    data = logs[encoding].read_bytes()
    chunks = 0
    data_end: DataEnd | None = None
    footer: Footer | None = None
    for rec in StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records:
        if isinstance(rec, Chunk):
            raw = zstandard.ZstdDecompressor().decompress(
                rec.data, max_output_size=rec.uncompressed_size
            )
            assert len(raw) == rec.uncompressed_size <= CHUNK_LIMIT
            assert rec.uncompressed_crc == zlib.crc32(raw) != 0
            chunks += 1
        elif isinstance(rec, DataEnd):
            data_end = rec
        elif isinstance(rec, Footer):
            footer = rec
    assert chunks > 1
    assert data_end is not None
    assert footer is not None
    # DataEnd (13 bytes) ends the data section, right before the summary.
    assert data_end.data_section_crc == zlib.crc32(data[: footer.summary_start - 13]) != 0
    footer_at = len(data) - 8 - (1 + 8 + 20)
    head = struct.pack("<BQQQ", 0x02, 20, footer.summary_start, footer.summary_offset_start)
    assert data[footer_at : footer_at + 25] == head
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start : footer_at + 25]) != 0


def test_same_seed_gives_identical_bytes(tmp_path: Path, logs: dict[Encoding, Path]) -> None:
    again = tmp_path / "again.mcap"
    record(ks(), again, steps=STEPS, seed=SEED, encoding=Encoding.PROTOBUF, t0_ns=T0)
    assert again.read_bytes() == logs[Encoding.PROTOBUF].read_bytes()
    other = tmp_path / "other.mcap"
    record(ks(), other, steps=STEPS, seed=SEED + 1, encoding=Encoding.PROTOBUF, t0_ns=T0)
    assert other.read_bytes() != again.read_bytes()


def test_measurement_offset_and_actuator_map_in_the_log(tmp_path: Path) -> None:
    """/plant/y carries y + y_offset; u = Cc xc + Dc (y - y_offset) per sample."""
    base = ks()
    c = base.controller
    off = np.array([3.0, -1.5])
    D = np.array([[0.05, -0.02], [0.01, 0.04]])
    model = base.with_controller(Controller(c.A, c.B, c.C, D, y_offset=off))
    path = tmp_path / "offset.mcap"
    n = 4000
    record(model, path, steps=n, seed=1)
    v = read_log(path, Encoding.PROTOBUF, seeking=True)["values"]
    y, u, x, xc = (v[t] for t, _ in TOPICS)
    assert c.C is not None
    np.testing.assert_allclose(
        u, xc @ c.C.T + (y - off) @ D.T, rtol=0, atol=1e-12 * np.abs(u).max()
    )
    # y - y_offset - C x is the white sensor noise v: mean 0 to within 5 standard errors.
    assert base.plant is not None
    noise = y - off - x @ base.plant.C.T
    assert np.all(np.abs(noise.mean(axis=0)) < 5.0 * np.sqrt(0.1 / n))
    with open(path, "rb") as fh:
        (att,) = list(make_reader(fh).iter_attachments())
    assert same_model(loads_model(att.data.decode()), model)


def test_stop_request_closes_the_log_with_what_was_written(tmp_path: Path) -> None:
    calls = []

    def should_stop() -> bool:
        calls.append(1)
        return len(calls) > 3  # stop before the 4th block

    path = tmp_path / "stopped.mcap"
    result = record(ks(), path, steps=10_000, seed=4, block_size=1000, should_stop=should_stop)
    assert (result.samples, result.interrupted) == (3000, True)
    got = read_log(path, Encoding.PROTOBUF, seeking=True)
    np.testing.assert_array_equal(got["sequence"], np.repeat(np.arange(3000), 4))
    truth = simulate(ks(), 3000, 4)
    np.testing.assert_array_equal(got["values"]["/plant/x"], truth.x)
    with open(path, "rb") as fh:
        (meta,) = list(make_reader(fh).iter_metadata())
    assert meta.metadata["interrupted"] == "true"
    assert meta.metadata["samples"] == "3000"
    assert meta.metadata["steps"] == "10000"
    assert list(tmp_path.iterdir()) == [path]


def test_failure_mid_recording_leaves_nothing(tmp_path: Path) -> None:
    def boom() -> bool:
        raise RuntimeError("disk on fire")

    path = tmp_path / "never.mcap"
    with pytest.raises(RuntimeError, match="disk on fire"):
        record(ks(), path, steps=1000, seed=1, should_stop=boom)
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_without_force(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(OutputError, match="exists"):
        record(ks(), path, steps=10, seed=1)
    assert path.read_bytes() == b"precious"
    record(ks(), path, steps=10, seed=1, force=True)
    assert path.read_bytes().startswith(b"\x89MCAP0\r\n")


def _readme_commands() -> list[list[str]]:
    lines = (SAMPLE_LOGS / "README.md").read_text().splitlines()
    return [
        shlex.split(line.strip())[1:]
        for line in lines
        if line.strip().startswith("confaudit record ")
    ]


def _content(path: Path) -> tuple[list[Any], list[Any], list[Any]]:
    """Messages, attachments and metadata of a log: what the file says, independent of the
    zstd build that compressed its chunks (so a library upgrade does not break the pin)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        msgs = [
            (ch.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
        atts = [(a.name, a.media_type, a.data) for a in reader.iter_attachments()]
        meta = [(m.name, m.metadata) for m in reader.iter_metadata()]
    return msgs, atts, meta


def _same_sample_log(got: Path, want: Path) -> None:
    """The same log but for the last bits of its numbers.

    Records, times, sequences, metadata and (binary) payload sizes exactly; the values to
    ``rel=1e-9`` of their scale, the model attachment to ``rel=1e-12``: a bundled model is
    discretised (ZOH, ``scipy.linalg.expm``) when it is loaded, and another machine's BLAS
    gives other last bits, which the closed loop carries on (the same machine gives the same
    bytes: ``test_same_seed_gives_identical_bytes``).
    """
    (gm, ga, gmeta), (wm, wa, wmeta) = _content(got), _content(want)

    def without_model_hash(meta: list[Any]) -> list[Any]:
        return [(n, {k: v for k, v in md.items() if k != "model_sha256"}) for n, md in meta]

    assert without_model_hash(gmeta) == without_model_hash(wmeta)
    for meta, atts in ((gmeta, ga), (wmeta, wa)):  # the hash is the attachment's own
        model_text = next(d for n, _, d in atts if n == "model.toml")
        assert dict(meta)["confaudit"]["model_sha256"] == hashlib.sha256(model_text).hexdigest()
    # a JSON payload's length depends on the digits of its numbers
    binary = dict(wmeta)["confaudit"]["encoding"] != "json"
    assert [(t, s, lt, pt, binary and len(d)) for t, s, lt, pt, d in gm] == [
        (t, s, lt, pt, binary and len(d)) for t, s, lt, pt, d in wm
    ]
    assert [(n, mt) for n, mt, _ in ga] == [(n, mt) for n, mt, _ in wa]
    for (name, _, gd), (_, _, wd) in zip(ga, wa, strict=True):
        if name != "model.toml":
            assert gd == wd, name
            continue
        gmod, wmod = loads_model(gd.decode()), loads_model(wd.decode())
        assert (gmod.name, gmod.sample_time) == (wmod.name, wmod.sample_time)
        for part in ("plant", "controller"):
            for key, value in vars(getattr(wmod, part)).items():
                if isinstance(value, np.ndarray):
                    other = getattr(getattr(gmod, part), key)
                    np.testing.assert_allclose(other, value, rtol=1e-12, atol=1e-15, err_msg=key)
    gl, wl = read_log_data(got), read_log_data(want)
    for key in ("y", "u", "xc"):
        a, b = getattr(gl, key), getattr(wl, key)
        assert (a is None) == (b is None), key
        if b is not None:
            scale = float(np.max(np.abs(b)))
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * scale, err_msg=key)


def test_sample_logs_are_reproduced_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each committed sample log holds what its README command writes (pins determinism, to
    the last bits of the numbers: :func:`_same_sample_log`)."""
    commands = _readme_commands()
    names = sorted(p.name for p in SAMPLE_LOGS.glob("*.mcap"))
    assert sorted(Path(c[c.index("-o") + 1]).name for c in commands) == names
    assert {"three-tank-KS.mcap", "three-tank-KU.mcap", "three-tank-KI.mcap"} <= set(names)
    monkeypatch.chdir(REPO)
    for args in commands:
        out = tmp_path / Path(args[args.index("-o") + 1]).name
        args[args.index("-o") + 1] = str(out)
        assert main(args) == 0
        _same_sample_log(out, SAMPLE_LOGS / out.name)
    assert capsys.readouterr().err == ""


def test_truncated_log_loses_at_most_one_chunk(logs: dict[Encoding, Path]) -> None:
    """Small chunks: a non-seeking reader recovers every sample before the damage."""
    data = logs[Encoding.PROTOBUF].read_bytes()
    cut = int(len(data) * 0.6)
    with open(logs[Encoding.PROTOBUF], "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    complete = [c for c in summary.chunk_indexes if c.chunk_start_offset + c.chunk_length <= cut]
    # The last sample in a chunk that ends before the cut, from the (intact) index; all
    # samples before it are complete (the last one may continue in the next chunk).
    last = (max(c.message_end_time for c in complete) - T0) // 500_000_000
    stream = io.BufferedReader(_NonSeekable(io.BytesIO(data[:cut])))
    reader = make_reader(stream)
    seqs: list[int] = []
    damaged = False
    try:
        for _, _, m in reader.iter_messages(log_time_order=False):
            seqs.append(m.sequence)
    except Exception:  # the mcap reader raises several types on damage
        damaged = True
    assert damaged
    assert seqs == [k for k in range(STEPS) for _ in TOPICS][: len(seqs)]
    assert len(seqs) > 4 * last
    assert len(seqs) // 4 >= 0.6 * STEPS - STEPS * CHUNK_LIMIT / len(data) - 1


def test_write_log_to_a_stream_with_extra_metadata() -> None:
    buf = io.BytesIO()
    blocks = simulate_blocks(ks(), 300, 2, block_size=128)
    extra = {"source_file": "plant.csv", "source_sha256": "0" * 64}
    result = write_log(buf, ks(), blocks, steps=300, seed=2, extra_metadata=extra)
    assert (result.samples, result.interrupted, result.messages) == (300, False, 1200)
    buf.seek(0)
    (meta,) = list(make_reader(buf).iter_metadata())
    assert set(meta.metadata) == METADATA_KEYS | set(extra)
    assert meta.metadata["source_file"] == "plant.csv"
    assert set(METADATA_KEYS) == set(write_module.METADATA_KEYS)


def test_write_log_refuses_inconsistent_input() -> None:
    with pytest.raises(RecordError, match="may not override"):
        write_log(io.BytesIO(), ks(), [], steps=10, seed=0, extra_metadata={"samples": "999999"})
    other = load_model(bundled_model_path("three-tank-KU"))
    blocks = list(simulate_blocks(other, 10, 0))  # vector sizes agree: fine
    write_log(io.BytesIO(), ks(), blocks, steps=10, seed=0)
    b = blocks[0]
    narrow = Block(0, b.y[:, :1], b.u, b.x, b.xc)
    with pytest.raises(RecordError, match="sizes"):
        write_log(io.BytesIO(), ks(), [narrow], steps=10, seed=0)
    with pytest.raises(RecordError, match="ended after 10 of 20"):
        write_log(io.BytesIO(), ks(), blocks, steps=20, seed=0)


def test_stop_before_the_first_block_gives_an_empty_but_valid_log(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    result = record(ks(), path, steps=1000, seed=1, should_stop=lambda: True)
    assert (result.samples, result.interrupted) == (0, True)
    for seeking in (True, False):
        with open(path, "rb") as fh:
            assert list(open_reader(fh, seeking=seeking).iter_messages()) == []
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        (meta,) = list(reader.iter_metadata())
        (att,) = list(reader.iter_attachments())
    assert (meta.metadata["samples"], meta.metadata["interrupted"]) == ("0", "true")
    assert same_model(loads_model(att.data.decode()), ks())
