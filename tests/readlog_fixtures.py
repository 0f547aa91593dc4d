"""MCAP fixtures for the reader's tests, written with the ``mcap`` writers themselves.

Independent of confaudit's recorder: payloads come from real protobuf classes
(``SerializeToString``), ``mcap_ros2``'s CDR encoder and :func:`json.dumps`, laid out as
LOG_LAYOUT.md pins them. The reference readers here use only the ``mcap`` library.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.data_stream import ReadDataStream
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory as PbDecoders
from mcap_protobuf.schema import build_file_descriptor_set
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

import confaudit

Encoding = Literal["protobuf", "ros2", "json"]

T0_NS = 1_700_000_000_123_456_789
TS = 0.5
TOPICS = {"/plant/y": 2, "/plant/u": 1, "/plant/x": 3, "/controller/xc": 3}

FLOAT64_MULTIARRAY = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding elements at front of data
================================================================================
MSG: std_msgs/MultiArrayDimension
string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
"""
VECTOR_JSON_SCHEMA = (
    b'{"type": "object", "properties": {"data": {"type": "array", "items": '
    b'{"type": "number"}}}, "required": ["data"]}'
)


def model_toml() -> str:
    """A real bundled model file (what the recorder attaches)."""
    return (
        Path(confaudit.__file__).parent / "model" / "bundled" / "three-tank-KS.toml"
    ).read_text()


def signals(n: int, seed: int, topics: Mapping[str, int] = TOPICS) -> dict[str, np.ndarray]:
    """Random float64 vectors per topic (exactly representable in every encoding)."""
    rng = np.random.default_rng(seed)
    return {
        t: rng.standard_normal((n, d)) * 10.0 ** rng.integers(-3, 4, (n, d))
        for t, d in topics.items()
    }


def proto_class(
    name: str = "Vector",
    package: str = "confaudit",
    fields: tuple[tuple[str, int, int], ...] = (("data", 1, 1),),
) -> Any:
    """A protobuf message class built from a descriptor (no generated code).

    ``fields`` are ``(name, number, FieldDescriptorProto.Type)``; all repeated except
    names starting with ``s_``.
    """
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{package}/{name.lower()}.proto", package=package, syntax="proto3"
    )
    msg = fdp.message_type.add(name=name)
    for fname, number, ftype in fields:
        label = (
            descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
            if fname.startswith("s_")
            else descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
        )
        msg.field.add(name=fname, number=number, type=ftype, label=label)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{package}.{name}"))


def _compression(name: str) -> CompressionType:
    return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[
        name
    ]


def write_log(
    target: str | Path | io.BytesIO,
    data: Mapping[str, np.ndarray],
    *,
    encoding: Encoding = "protobuf",
    ts: float = TS,
    t0_ns: int = T0_NS,
    chunk_size: int = 256 * 1024,
    compression: str = "zstd",
    attach_model: bool = True,
    metadata: bool = True,
    crcs: bool = True,
    chunked: bool = True,
    attachment: bytes | None = None,
    times: Callable[[int], int] | None = None,
    stated_t0: str | None = None,
) -> None:
    """Write ``data`` as LOG_LAYOUT.md pins it (all topics of sample k before k+1);
    ``attachment`` replaces the bytes of the ``model.toml`` attachment, ``times`` the log
    time of sample ``k`` and ``stated_t0`` the metadata's ``t0_ns``."""
    out = open(target, "wb") if isinstance(target, (str, Path)) else target  # noqa: SIM115
    w = Writer(
        out,
        chunk_size=chunk_size,
        compression=_compression(compression),
        enable_crcs=crcs,
        enable_data_crcs=crcs,
        use_chunking=chunked,
    )
    w.start(profile="ros2" if encoding == "ros2" else "", library="confaudit-tests")
    if encoding == "protobuf":
        cls = proto_class()
        sid = w.register_schema(
            "confaudit.Vector", "protobuf", build_file_descriptor_set(cls).SerializeToString()
        )

        def enc(v: np.ndarray) -> bytes:
            return bytes(cls(data=v.tolist()).SerializeToString())

        menc = "protobuf"
    elif encoding == "ros2":
        sid = w.register_schema(
            "std_msgs/msg/Float64MultiArray", "ros2msg", FLOAT64_MULTIARRAY.encode()
        )
        cdr = serialize_dynamic("std_msgs/msg/Float64MultiArray", FLOAT64_MULTIARRAY)[
            "std_msgs/msg/Float64MultiArray"
        ]

        def enc(v: np.ndarray) -> bytes:
            return bytes(cdr({"layout": {"dim": [], "data_offset": 0}, "data": v.tolist()}))

        menc = "cdr"
    else:
        sid = w.register_schema("confaudit.Vector", "jsonschema", VECTOR_JSON_SCHEMA)

        def enc(v: np.ndarray) -> bytes:
            return json.dumps({"data": v.tolist()}).encode()

        menc = "json"
    ids = {t: w.register_channel(t, menc, sid) for t in data}
    if attach_model:
        data_bytes = model_toml().encode() if attachment is None else attachment
        w.add_attachment(0, t0_ns, "model.toml", "application/toml", data_bytes)
    n = next(iter(data.values())).shape[0]
    for k in range(n):
        t = t0_ns + round(k * ts * 1e9) if times is None else times(k)
        for topic, values in data.items():
            w.add_message(ids[topic], t, enc(values[k]), t, sequence=k)
    if metadata:
        w.add_metadata(
            "confaudit",
            {
                "tool_version": confaudit.__version__,
                "seed": "7",
                "steps": str(n),
                "samples": str(n),
                "encoding": encoding,
                "sample_time": repr(ts),
                "t0_ns": str(t0_ns) if stated_t0 is None else stated_t0,
                "interrupted": "false",
                "created_by": "confaudit record",
            },
        )
    w.finish()
    if out is not target:
        out.close()


def log_bytes(data: Mapping[str, np.ndarray], **kw: Any) -> bytes:
    buf = io.BytesIO()
    write_log(buf, data, **kw)
    return buf.getvalue()


class JsonDecoders(McapDecoderFactory):
    """JSON messages as dicts (the ``mcap`` package ships no JSON decoder)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        return json.loads if message_encoding == "json" else None


def reference_messages(raw: bytes, field: str = "data") -> dict[str, list[tuple[int, list[float]]]]:
    """``topic -> [(log_time, values)]`` by the plain library loop, in file order."""
    reader = make_reader(
        io.BytesIO(raw), decoder_factories=[PbDecoders(), Ros2Decoders(), JsonDecoders()]
    )
    out: dict[str, list[tuple[int, list[float]]]] = {}
    for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
        value = decoded
        for part in field.split("."):
            value = value[part] if isinstance(value, dict) else getattr(value, part)
        values = (
            list(value)
            if isinstance(value, (list, tuple)) or hasattr(value, "__len__")
            else [value]
        )
        out.setdefault(channel.topic, []).append((message.log_time, [float(v) for v in values]))
    return out


def chunk_samples(
    raw: bytes, topic: str = "/plant/y", ts: float = TS, t0_ns: int = T0_NS
) -> list[tuple[int, int, set[int]]]:
    """``(offset, length, grid samples of topic)`` for each chunk, read by the library."""
    summary = make_reader(io.BytesIO(raw)).get_summary()
    assert summary is not None
    ids = {c.id for c in summary.channels.values() if c.topic == topic}
    out = []
    for ci in summary.chunk_indexes:
        stream = ReadDataStream(
            io.BytesIO(raw[ci.chunk_start_offset + 9 : ci.chunk_start_offset + ci.chunk_length])
        )
        chunk = Chunk.read(stream)
        ks = {
            round((r.log_time - t0_ns) / (ts * 1e9))
            for r in breakup_chunk(chunk, validate_crc=True)
            if isinstance(r, Message) and r.channel_id in ids
        }
        out.append((ci.chunk_start_offset, ci.chunk_length, ks))
    return out
