"""Bulk payload encoders vs the libraries' own encoders and decoders (property tests).

The recorder builds payloads with numpy; they must be byte for byte what
``protobuf``'s ``SerializeToString()``, ``mcap_ros2``'s CDR encoder and ``json.dumps``
write, and decode to the same bits with the decoder factories.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_protobuf.writer import Writer as ProtobufWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from confaudit.logs.schemas import (
    PROTO_MESSAGE,
    ROS2_DATATYPE,
    ROS2_SCHEMA_TEXT,
    Encoding,
    channel_encoding,
    encode_cdr,
    encode_json,
    encode_protobuf,
    protobuf_file_descriptor_set,
)


def vector_class() -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(protobuf_file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(PROTO_MESSAGE))


VECTOR = vector_class()
ROS2_ENCODE = serialize_dynamic(ROS2_DATATYPE, ROS2_SCHEMA_TEXT)[ROS2_DATATYPE]


def schema(encoding: Encoding) -> Schema:
    enc = channel_encoding(encoding)
    return Schema(id=1, name=enc.schema_name, encoding=enc.schema_encoding, data=enc.schema_data)


PROTO_DECODE = ProtobufDecoderFactory().decoder_for("protobuf", schema(Encoding.PROTOBUF))
ROS2_DECODE = Ros2DecoderFactory().decoder_for("cdr", schema(Encoding.ROS2))

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
any_number = st.floats(allow_nan=False, allow_infinity=True, width=64)


def rows(elements: st.SearchStrategy[float], max_n: int = 40) -> st.SearchStrategy[np.ndarray]:
    shape = st.tuples(st.integers(1, 4), st.integers(0, max_n))
    return hnp.arrays(np.float64, shape, elements=elements)


def same_bits(a: Any, b: Any) -> bool:
    """Equal as float64 bit patterns (so -0.0 differs from 0.0)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return x.shape == y.shape and np.array_equal(x.view(np.uint64), y.view(np.uint64))


@settings(max_examples=200, deadline=None)
@given(rows(any_number))
def test_protobuf_payload_is_serialize_to_string(arr: np.ndarray) -> None:
    payloads = encode_protobuf(arr)
    assert len(payloads) == arr.shape[0]
    for row, payload in zip(arr, payloads, strict=True):
        assert payload == VECTOR(data=row.tolist()).SerializeToString()
        assert PROTO_DECODE is not None
        assert same_bits(list(PROTO_DECODE(payload).data), row)


@settings(max_examples=200, deadline=None)
@given(rows(any_number))
def test_cdr_payload_is_what_mcap_ros2_encodes(arr: np.ndarray) -> None:
    payloads = encode_cdr(arr)
    for row, payload in zip(arr, payloads, strict=True):
        msg = {"layout": {"dim": [], "data_offset": 0}, "data": row.tolist()}
        assert payload == ROS2_ENCODE(msg)
        if row.size:
            assert len(payload) == 20 + 8 * row.size
        assert ROS2_DECODE is not None
        decoded = ROS2_DECODE(payload)
        assert same_bits(list(decoded.data), row)
        assert list(decoded.layout.dim) == []


@settings(max_examples=200, deadline=None)
@given(rows(finite))
def test_json_payload_is_json_dumps_and_round_trips(arr: np.ndarray) -> None:
    for row, payload in zip(arr, encode_json(arr), strict=True):
        assert payload == json.dumps({"data": row.tolist()}).encode()
        assert same_bits(json.loads(payload)["data"], row)


def test_json_refuses_nan_and_infinity() -> None:
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="NaN"):
            encode_json(np.array([[1.0, bad]]))


def test_long_vector_needs_a_multi_byte_varint() -> None:
    row = np.random.default_rng(3).standard_normal((1, 20_000))  # 160000 bytes: 3-byte varint
    (payload,) = encode_protobuf(row)
    assert payload == VECTOR(data=row[0].tolist()).SerializeToString()
    assert payload[:4] == b"\x0a\x80\xe2\x09"


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 5).flatmap(
        lambda count: st.lists(
            hnp.arrays(np.float64, st.tuples(st.just(count), st.integers(0, 6)), elements=finite),
            min_size=1,
            max_size=4,
        )
    ),
    st.sampled_from(list(Encoding)),
)
def test_interleaved_payloads_are_the_per_topic_payloads_in_log_order(
    arrays: list[np.ndarray], encoding: Encoding
) -> None:
    enc = channel_encoding(encoding)
    per_topic = [enc.encode(a) for a in arrays]
    expected = [per_topic[j][i] for i in range(arrays[0].shape[0]) for j in range(len(arrays))]
    assert enc.encode_interleaved(arrays) == expected
    assert all(
        len(p) <= enc.max_payload(a.shape[1])
        for a, ps in zip(arrays, per_topic, strict=True)
        for p in ps
    )


def test_non_native_and_non_contiguous_input() -> None:
    base = np.random.default_rng(1).standard_normal((6, 8))
    view = base[::2, 1::2]  # strided
    big = view.astype(">f8")  # big-endian
    for arr in (view, big):
        assert encode_protobuf(arr) == [VECTOR(data=r.tolist()).SerializeToString() for r in view]


def test_payloads_equal_what_the_libraries_own_writers_write() -> None:
    """mcap_protobuf's and mcap_ros2's public writers encode the same vectors identically."""
    arr = np.random.default_rng(9).standard_normal((5, 3))
    buf = io.BytesIO()
    pw = ProtobufWriter(buf)
    for k, row in enumerate(arr):
        pw.write_message("/v", VECTOR(data=row.tolist()), k, k, k)
    pw.finish()
    buf.seek(0)
    got = [m.data for _, _, m in make_reader(buf).iter_messages()]
    assert got == encode_protobuf(arr)

    buf = io.BytesIO()
    rw = Ros2Writer(buf)
    sch = rw.register_msgdef(ROS2_DATATYPE, ROS2_SCHEMA_TEXT)
    for k, row in enumerate(arr):
        msg = {"layout": {"dim": [], "data_offset": 0}, "data": row.tolist()}
        rw.write_message("/v", sch, msg, k, k, k)
    rw.finish()
    buf.seek(0)
    got = [m.data for _, _, m in make_reader(buf).iter_messages()]
    assert got == encode_cdr(arr)
