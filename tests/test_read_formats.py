"""Reading intact logs: our layout in every encoding, foreign writers, topics and fields."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.descriptor_pb2 import FieldDescriptorProto as FDP
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.writer import Writer as ProtobufWriter
from mcap_ros2.writer import Writer as Ros2Writer

from confaudit.errors import LogError
from confaudit.logs.read import TopicField, parse_topic_field, read_log, read_log_bytes
from readlog_fixtures import (
    FLOAT64_MULTIARRAY,
    T0_NS,
    TS,
    log_bytes,
    model_toml,
    proto_class,
    reference_messages,
    signals,
    write_log,
)

ENCODINGS = ("protobuf", "ros2", "json")


def _reference_grid(raw: bytes, topic: str, field: str = "data") -> np.ndarray:
    """The topic's values by the plain ``mcap`` decoding loop, on the grid of its times."""
    msgs = reference_messages(raw, field)[topic]
    t0 = min(t for t, _ in msgs)
    k = [round((t - t0) / (TS * 1e9)) for t, _ in msgs]
    out = np.full((max(k) + 1, len(msgs[0][1])), np.nan)
    for kk, (_, v) in zip(k, msgs, strict=True):
        out[kk] = v
    return out


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_own_layout_read_exactly(encoding: str, tmp_path: Path) -> None:
    sig = signals(240, seed=3)
    path = tmp_path / f"log-{encoding}.mcap"
    write_log(path, sig, encoding=encoding, chunk_size=8 * 1024)  # type: ignore[arg-type]
    d = read_log(path)
    assert d.used_fast_path
    assert d.samples == 240
    assert d.t0_ns == T0_NS
    assert d.sample_time == TS
    assert d.sample_time_source == "metadata"
    assert np.array_equal(d.y, sig["/plant/y"])
    assert d.xc is not None
    assert np.array_equal(d.xc, sig["/controller/xc"])
    assert d.u is not None
    assert np.array_equal(d.u, sig["/plant/u"])
    assert d.model_toml == model_toml()
    assert d.metadata["confaudit"]["encoding"] == encoding
    assert not d.damage.damaged
    assert d.missing_samples == 0
    summary = make_reader(io.BytesIO(path.read_bytes())).get_summary()
    assert summary is not None
    assert d.damage.chunks_total == len(summary.chunk_indexes) > 1
    assert {c.topic: c.messages for c in d.channels} == dict.fromkeys(sig, 240)
    assert not d.y.flags.writeable


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_fast_path_equals_library_path_and_plain_loop(encoding: str, compression: str) -> None:
    sig = signals(150, seed=11)
    sig["/plant/y"][[3, 40, 41], 1] = [np.nan, np.inf, -np.inf]
    raw = log_bytes(sig, encoding=encoding, chunk_size=2048, compression=compression)
    fast = read_log_bytes(raw)
    slow = read_log_bytes(raw, allow_fast=False)
    assert fast.used_fast_path
    assert not slow.used_fast_path
    for a, b in ((fast.y, slow.y), (fast.xc, slow.xc), (fast.u, slow.u)):
        assert a is not None
        assert b is not None
        assert np.array_equal(a, b, equal_nan=True)
    ref = _reference_grid(raw, "/controller/xc")
    assert np.array_equal(fast.xc, ref)
    ref_y = _reference_grid(raw, "/plant/y")
    ref_y[~np.isfinite(ref_y).all(axis=1)] = np.nan
    assert np.array_equal(fast.y, ref_y, equal_nan=True)
    assert fast.damage.nonfinite_samples == slow.damage.nonfinite_samples == 3
    assert fast.damage.missing_ranges == ((3, 4), (40, 42))


def test_unchunked_file_is_read() -> None:
    sig = signals(50, seed=2)
    d = read_log_bytes(log_bytes(sig, chunked=False))
    assert np.array_equal(d.y, sig["/plant/y"])
    assert d.used_fast_path
    assert d.damage.chunks_total == 0
    assert not d.damage.damaged


def test_ros2_library_writer_other_topic_and_field_name() -> None:
    """A log written by mcap_ros2's writer on a topic of another name."""
    rng = np.random.default_rng(5)
    values = rng.standard_normal((80, 2))
    buf = io.BytesIO()
    w = Ros2Writer(buf, chunk_size=1024)
    schema = w.register_msgdef("std_msgs/msg/Float64MultiArray", FLOAT64_MULTIARRAY)
    custom = w.register_msgdef(
        "tank_msgs/msg/Levels",
        "std_msgs/Header header\nLevelPair reading\nstring note\n"
        "================================================================================\n"
        "MSG: tank_msgs/LevelPair\nfloat64[] values\nint32 quality\n"
        "================================================================================\n"
        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
    )
    for k in range(80):
        t = 5_000_000_000 + k * 100_000_000
        w.write_message(
            "/tank/levels",
            schema,
            {"layout": {"dim": [], "data_offset": 0}, "data": values[k].tolist()},
            log_time=t,
            publish_time=t,
            sequence=k,
        )
        w.write_message(
            "/tank/custom",
            custom,
            {
                "header": {"stamp": {"sec": k, "nanosec": 0}, "frame_id": "tank"},
                "reading": {"values": (values[k] * 2).tolist(), "quality": k},
                "note": "ok",
            },
            log_time=t,
            publish_time=t,
            sequence=k,
        )
    w.finish()
    raw = buf.getvalue()
    d = read_log_bytes(raw, measurement=[parse_topic_field("/tank/levels")])
    assert d.used_fast_path
    assert d.profile == "ros2"
    assert np.array_equal(d.y, values)
    assert d.sample_time == pytest.approx(0.1)
    assert d.sample_time_source == "message spacing"
    assert d.xc is None
    assert d.u is None
    assert d.model_toml is None
    # A nested field of a custom type: found by default (the only float64[]) or by name.
    by_default = read_log_bytes(raw, measurement=[TopicField("/tank/custom")])
    named = read_log_bytes(raw, measurement=[parse_topic_field("/tank/custom:reading.values")])
    assert not named.used_fast_path
    assert np.array_equal(named.y, 2 * values)
    assert np.array_equal(by_default.y, named.y)
    # Scalar int field, and a state channel read from the other topic.
    scalar = read_log_bytes(
        raw,
        measurement=[parse_topic_field("/tank/custom:reading.quality")],
        controller_state=parse_topic_field("/tank/levels:data"),
    )
    assert np.array_equal(scalar.y[:, 0], np.arange(80.0))
    assert scalar.xc is not None
    assert np.array_equal(scalar.xc, values)
    with pytest.raises(LogError, match=r"/tank/custom.*'note' is not numeric"):
        read_log_bytes(raw, measurement=[parse_topic_field("/tank/custom:note")])
    with pytest.raises(LogError, match=r"/tank/custom.*no field 'reading.valuez'"):
        read_log_bytes(raw, measurement=[parse_topic_field("/tank/custom:reading.valuez")])


def test_two_sensors_on_two_protobuf_topics_concatenated_in_order() -> None:
    """mcap_protobuf's writer, two sensors at the same rate, one with gaps and a duplicate."""
    rng = np.random.default_rng(8)
    a, b = rng.standard_normal((60, 1)), rng.standard_normal((60, 2))
    level_cls = proto_class(
        "Level", "plant", (("s_height", 1, FDP.TYPE_DOUBLE), ("s_id", 2, FDP.TYPE_INT32))
    )
    flow_cls = proto_class(
        "Flows", "plant", (("rates", 3, FDP.TYPE_DOUBLE), ("ids", 4, FDP.TYPE_INT32))
    )
    buf = io.BytesIO()
    with ProtobufWriter(buf, chunk_size=2048) as w:
        for k in range(60):
            t = 10**12 + k * 250_000_000
            if k not in (10, 11):
                w.write_message(
                    "/s/level", level_cls(s_height=a[k, 0], s_id=k), log_time=t, publish_time=t
                )
            # The flow sensor is stamped 3 ms late: still on the same grid point.
            w.write_message(
                "/s/flow",
                flow_cls(rates=b[k].tolist(), ids=[k]),
                log_time=t + 3_000_000,
                publish_time=t,
            )
            if k == 20:
                w.write_message(
                    "/s/flow",
                    flow_cls(rates=[9.0, 9.0], ids=[0]),
                    log_time=t + 4_000_000,
                    publish_time=t,
                )
    raw = buf.getvalue()
    d = read_log_bytes(
        raw,
        measurement=[parse_topic_field("/s/level:s_height"), parse_topic_field("/s/flow")],
        expected_dims=3,
        align="nearest",
    )
    expect = np.hstack([a, b])
    expect[[10, 11]] = np.nan
    assert np.array_equal(d.y, expect, equal_nan=True)
    assert d.missing_samples == 2
    assert d.damage.missing_ranges == ((10, 12),)
    assert not d.damage.damaged
    # the second topic is brought onto the first one's grid: the late resend is not the
    # nearest message to grid point 20, so it is left unused (and no duplicate dropped)
    assert [(s.alignment, s.unused, s.duplicates) for s in d.sources] == [
        ("grid", 0, 0),
        ("nearest", 1, 0),
    ]
    assert [s.field for s in d.sources] == ["s_height", "rates"]
    # held (the default), the latest message of grid point 20 is the resend
    held = read_log_bytes(
        raw,
        measurement=[parse_topic_field("/s/level:s_height"), parse_topic_field("/s/flow")],
    )
    expect[20, 1:] = 9.0
    assert np.array_equal(held.y, expect, equal_nan=True)
    with pytest.raises(LogError, match="n_y = 2"):
        read_log_bytes(
            raw,
            measurement=[TopicField("/s/level", "s_height"), TopicField("/s/flow")],
            expected_dims=2,
        )
    # without a field, the lone scalar double of Level is taken, and said to be inferred
    lone = read_log_bytes(raw, measurement=[TopicField("/s/level")])
    assert (lone.sources[0].field, lone.sources[0].field_inferred) == ("s_height", True)
    assert np.array_equal(lone.y, expect[:, :1], equal_nan=True)


def test_json_without_schema_and_with_odd_whitespace() -> None:
    """Schemaless JSON: field inferred from the first message; formatting is irrelevant."""
    rng = np.random.default_rng(9)
    v = rng.standard_normal((40, 3))
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=512, compression=CompressionType.LZ4)
    w.start()
    cid = w.register_channel("/js", "json", 0)
    for k in range(40):
        text = json.dumps({"vals": v[k].tolist()}, indent=(k % 3) or None)
        if k == 5:
            text = '{"vals":[' + ",".join(map(repr, v[k].tolist())) + "]}"
        w.add_message(cid, k * 1_000_000, text.encode(), k * 1_000_000)
    w.finish()
    raw = buf.getvalue()
    fast = read_log_bytes(raw, measurement=[TopicField("/js")])
    slow = read_log_bytes(raw, measurement=[TopicField("/js")], allow_fast=False)
    assert fast.used_fast_path
    assert np.array_equal(fast.y, v)
    assert np.array_equal(slow.y, v)
    assert fast.sample_time == pytest.approx(1e-3)


def test_deviating_payload_falls_back_with_identical_result() -> None:
    """One JSON payload outside the fixed layout sends the channel to the library path."""
    sig = signals(30, seed=4)
    raw = log_bytes(sig, encoding="json", chunk_size=1024)
    base = read_log_bytes(raw)
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=1024)
    w.start()
    cid = w.register_channel("/plant/y", "json", 0)
    for k in range(30):
        doc = {"data": sig["/plant/y"][k].tolist()}
        if k == 7:
            doc["extra"] = "not a number"  # same numbers, another key: not the fixed layout
        w.add_message(cid, T0_NS + k * 500_000_000, json.dumps(doc).encode(), 0)
    w.finish()
    d = read_log_bytes(buf.getvalue(), measurement=[TopicField("/plant/y", "data")])
    assert not d.used_fast_path
    assert np.array_equal(d.y, base.y)


def test_sample_time_from_attachment_and_argument() -> None:
    sig = signals(20, seed=1)
    raw = log_bytes(sig, metadata=False)
    d = read_log_bytes(raw)
    assert d.sample_time_source == "model.toml"
    assert d.sample_time == TS
    d = read_log_bytes(raw, sample_time=0.25)
    assert d.sample_time_source == "argument"
    assert d.samples == 39
    assert d.missing_samples == 19
    assert d.damage.missing_ranges[0] == (1, 2)
    raw = log_bytes(sig, metadata=False, attach_model=False, ts=0.1)
    d = read_log_bytes(raw)
    assert d.sample_time_source == "message spacing"
    assert d.sample_time == pytest.approx(0.1)
    assert np.array_equal(d.y, sig["/plant/y"])


def test_time_window() -> None:
    sig = signals(100, seed=6)
    raw = log_bytes(sig)
    d = read_log_bytes(raw, start=10.0, end=20.0)
    assert d.samples == 21
    assert d.t0_ns == T0_NS + 20 * 500_000_000
    assert np.array_equal(d.y, sig["/plant/y"][20:41])
    assert d.xc is not None
    assert np.array_equal(d.xc, sig["/controller/xc"][20:41])
    d = read_log_bytes(raw, start=10.2)
    assert d.samples == 79
    with pytest.raises(LogError, match="holds no samples"):
        read_log_bytes(raw, start=60.0)


def test_parse_topic_field() -> None:
    assert parse_topic_field("/plant/y") == TopicField("/plant/y", None)
    assert parse_topic_field("/a/b:pose.position") == TopicField("/a/b", "pose.position")
    assert str(TopicField("/a", "x.y")) == "/a:x.y"
    for bad in ("", ":x", "/a:"):
        with pytest.raises(LogError):
            parse_topic_field(bad)


def test_one_topic_on_two_channels_is_merged_in_file_order() -> None:
    """A recorder restart can re-register a topic: both channels are read, first kept."""
    rng = np.random.default_rng(12)
    v = rng.standard_normal((30, 2))
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=400)
    w.start()
    a = w.register_channel("/plant/y", "json", 0)
    b = w.register_channel("/plant/y", "json", 0, metadata={"restart": "1"})
    for k in range(30):
        t = T0_NS + k * 500_000_000
        w.add_message(a if k % 3 else b, t, json.dumps({"data": v[k].tolist()}).encode(), t)
        if k == 10:  # a late duplicate on the other channel: the first one (file order) wins
            w.add_message(b, t, json.dumps({"data": [0.0, 0.0]}).encode(), t)
    w.finish()
    d = read_log_bytes(buf.getvalue(), sample_time=TS)
    assert np.array_equal(d.y, v)
    assert [c.id for c in d.channels] == [a, b]
    assert any("1 messages on /plant/y share a grid point" in n for n in d.damage.notes)
