"""Logs the reader must refuse, each with one line naming the problem."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from confaudit.errors import ConfauditError, LogError
from confaudit.logs.read import TopicField, read_log, read_log_bytes
from readlog_fixtures import T0_NS, log_bytes, proto_class, signals


def _one_line(exc: pytest.ExceptionInfo[LogError]) -> str:
    text = str(exc.value)
    assert text
    assert "\n" not in text
    assert isinstance(exc.value, ConfauditError)
    assert isinstance(exc.value, ValueError)
    return text


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (b"", "empty file"),
        (b"\x89MCA", "cut after 4 bytes"),
        (b"name = 'a model'\nsample_time = 0.5\n", "not an MCAP file"),
        (b"\x89PNG\r\n\x1a\n" + bytes(100), "not an MCAP file"),
    ],
)
def test_not_a_log(content: bytes, pattern: str, tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=pattern) as exc:
        read_log(path)
    _one_line(exc)


def test_unreadable_paths(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="cannot read log") as exc:
        read_log(tmp_path / "missing.mcap")
    _one_line(exc)
    with pytest.raises(LogError, match="cannot read log"):
        read_log(tmp_path)


def test_no_measurement_channel_and_unknown_topics() -> None:
    sig = signals(10, seed=1, topics={"/other/thing": 2, "/controller/xc": 1})
    raw = log_bytes(sig)
    with pytest.raises(
        LogError,
        match=r"measurement topic /plant/y is not in the log "
        r"\(topics: /controller/xc, /other/thing\)",
    ) as exc:
        read_log_bytes(raw)
    _one_line(exc)
    with pytest.raises(LogError, match="measurement topic /nope"):
        read_log_bytes(raw, measurement=[TopicField("/nope")])
    with pytest.raises(LogError, match="controller state topic /nope"):
        read_log_bytes(
            raw, measurement=[TopicField("/other/thing")], controller_state=TopicField("/nope")
        )
    with pytest.raises(LogError, match="actuator topic /nope"):
        read_log_bytes(raw, measurement=[TopicField("/other/thing")], actuator=TopicField("/nope"))


def test_dimension_mismatch() -> None:
    raw = log_bytes(signals(10, seed=2))
    with pytest.raises(
        LogError,
        match=r"measurement has 2 values per sample \(/plant/y:data \(2\)\) "
        r"but the model expects n_y = 3",
    ) as exc:
        read_log_bytes(raw, expected_dims=3)
    _one_line(exc)
    with pytest.raises(LogError, match="controller state /controller/xc:data has 3 values"):
        read_log_bytes(raw, expected_dims=2, expected_xc_dims=2)
    with pytest.raises(LogError, match="actuator /plant/u:data has 1 values"):
        read_log_bytes(raw, expected_u_dims=2)
    d = read_log_bytes(raw, expected_dims=2, expected_xc_dims=3, expected_u_dims=1)
    assert d.y.shape == (10, 2)


@pytest.mark.parametrize("allow_fast", [True, False])
@pytest.mark.parametrize("odd", [[1.0, 1.0, 1.0], []])
def test_a_vector_of_another_length_is_a_missing_sample(allow_fast: bool, odd: list[float]) -> None:
    """A message of the wrong width (or an empty vector) among good ones
    is damage, one missing sample, not a reason to refuse the whole log."""
    cls = proto_class()
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    from mcap_protobuf.schema import build_file_descriptor_set

    sid = w.register_schema(
        "confaudit.Vector", "protobuf", build_file_descriptor_set(cls).SerializeToString()
    )
    cid = w.register_channel("/plant/y", "protobuf", sid)
    for k in range(5):
        data = [1.0 + k, 2.0] if k != 3 else odd
        w.add_message(cid, T0_NS + k * 10**6, cls(data=data).SerializeToString(), 0)
    w.finish()
    d = read_log_bytes(buf.getvalue(), allow_fast=allow_fast)
    assert d.samples == 5 and d.missing_samples == 1
    assert d.y.shape == (5, 2) and np.isnan(d.y[3]).all()
    assert d.y[:3, 0].tolist() == [1.0, 2.0, 3.0] and d.y[4].tolist() == [5.0, 2.0]
    assert d.damage.undecodable_messages == 1 and d.damage.dropped_json()["total"] == 1


def test_all_measurements_nonfinite() -> None:
    sig = signals(10, seed=3)
    sig["/plant/y"][:, 0] = np.nan
    with pytest.raises(LogError, match="no usable measurement"):
        read_log_bytes(log_bytes(sig))


def _raw_log(encoding: str, schema_encoding: str, schema: bytes, payload: bytes) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    name = "tank_msgs/msg/Thing" if schema_encoding == "ros2msg" else "some.Type"
    sid = w.register_schema(name, schema_encoding, schema)
    cid = w.register_channel("/plant/y", encoding, sid)
    for k in range(3):
        w.add_message(cid, k, payload, k)
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize(
    ("encoding", "schema_encoding", "schema", "pattern"),
    [
        ("cbor", "", b"", "message encoding 'cbor' with schema encoding '' is not supported"),
        ("protobuf", "protobuf", b"\xff\xff garbage", "schema some.Type unusable"),
        ("cdr", "ros2msg", b"float64[ data\n", "schema tank_msgs/msg/Thing unusable"),
        ("json", "jsonschema", b"{not json", "JSON Schema unreadable"),
        ("cdr", "ros2msg", b"string label\n", "no repeated floating-point field"),
    ],
)
def test_unusable_schemas(encoding: str, schema_encoding: str, schema: bytes, pattern: str) -> None:
    with pytest.raises(LogError, match=pattern) as exc:
        read_log_bytes(_raw_log(encoding, schema_encoding, schema, b"\x00\x01\x00\x00"))
    _one_line(exc)


def test_undecodable_messages_are_missing_not_fatal() -> None:
    sig = signals(20, seed=4)
    raw = log_bytes(sig, encoding="json")
    # Same file but every payload of /plant/y replaced by broken JSON in three messages.
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    cid = w.register_channel("/plant/y", "json", 0)
    import json

    for k in range(20):
        text = json.dumps({"data": sig["/plant/y"][k].tolist()})
        if k in (4, 5, 17):
            text = text[:-3]
        w.add_message(cid, T0_NS + k * 500_000_000, text.encode(), 0)
    w.finish()
    d = read_log_bytes(
        buf.getvalue(), measurement=[TopicField("/plant/y", "data")], sample_time=0.5
    )
    assert d.damage.missing_ranges == ((4, 6), (17, 18))
    assert any("3 messages on /plant/y could not be decoded" in n for n in d.damage.notes)
    good = read_log_bytes(raw)
    ok = d.usable
    assert np.array_equal(d.y[ok], good.y[ok])


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from(["ros2", "protobuf", "json"]),
    st.one_of(st.text(max_size=200).map(str.encode), st.binary(max_size=200)),
    st.binary(max_size=64),
    st.one_of(st.none(), st.sampled_from(["data", "layout.dim", "a.b.c", "x"])),
)
def test_random_schemas_and_payloads_only_log_error(
    kind: str, schema: bytes, payload: bytes, field: str | None
) -> None:
    """Whatever a foreign file's schema and payload bytes are: a result or a LogError."""
    encoding, schema_encoding = {
        "ros2": ("cdr", "ros2msg"),
        "protobuf": ("protobuf", "protobuf"),
        "json": ("json", "jsonschema"),
    }[kind]
    raw = _raw_log(encoding, schema_encoding, schema, payload)
    try:
        d = read_log_bytes(raw, measurement=[TopicField("/plant/y", field)], sample_time=1e-8)
    except LogError as exc:
        assert "\n" not in str(exc)  # noqa: PT017 (any input; only the error type is fixed)
        return
    assert d.y.shape[0] == d.samples


def test_error_naming_a_hostile_topic_is_one_line() -> None:
    raw = log_bytes(signals(5, seed=1, topics={"/evil\ntopic\x1b[2J": 2}))
    with pytest.raises(LogError, match=r"/evil\\ntopic\\x1b\[2J") as exc:
        read_log_bytes(raw)
    _one_line(exc)
