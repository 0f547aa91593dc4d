"""The three channel encodings of the pinned log layout: schemas and payload encoders.

Every channel of a confaudit log carries one float64 vector per message (the pinned
log layout, LOG_LAYOUT.md). This module holds, for each encoding, the schema record
(name, schema encoding, schema bytes), the message encoding, and an encoder that turns
a block of rows (a ``(samples, n)`` float64 array) into one payload per row.

The encoders build payloads in bulk (a fixed prefix and a row's little-endian bytes
form one row of a numpy byte matrix, which numpy cuts into ``bytes`` objects), and
produce exactly the bytes that ``protobuf``'s ``SerializeToString()``, ``mcap_ros2``'s
CDR encoder and ``json.dumps`` produce for the same vector; the tests check this. No
mathematics here.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from google.protobuf import descriptor_pb2

from confaudit._validate import FloatArray

__all__ = [
    "JSON_SCHEMA",
    "PROTO_FILE",
    "PROTO_MESSAGE",
    "ROS2_DATATYPE",
    "ROS2_SCHEMA_TEXT",
    "ChannelEncoding",
    "Encoding",
    "cdr_prefix",
    "channel_encoding",
    "encode_cdr",
    "encode_json",
    "encode_protobuf",
    "protobuf_file_descriptor_set",
    "protobuf_prefix",
]


class Encoding(StrEnum):
    """How the vectors of a log are encoded (``--encoding``)."""

    PROTOBUF = "protobuf"
    ROS2 = "ros2"
    JSON = "json"


#: Proto3 file holding the message type of the ``protobuf`` encoding.
PROTO_FILE = "confaudit/vector.proto"
#: Full name of that message type (``message Vector { repeated double data = 1; }``).
PROTO_MESSAGE = "confaudit.Vector"

#: The ROS 2 message type of the ``ros2`` encoding.
ROS2_DATATYPE = "std_msgs/msg/Float64MultiArray"

_DEPRECATION_NOTE = (
    "# This was originally provided as an example message.\n"
    "# It is deprecated as of Foxy, it is recommended to create your own\n"
    "# semantically meaningful message.\n"
    "# However if you would like to continue using this please use the equivalent in "
    "example_msgs.\n"
)
_FLOAT64_MULTI_ARRAY = (
    _DEPRECATION_NOTE + "\n"
    "# Please look at the MultiArrayLayout message definition for\n"
    "# documentation on all multiarrays.\n"
    "\n"
    "MultiArrayLayout  layout        # specification of data layout\n"
    "float64[]         data          # array of data\n"
)
_MULTI_ARRAY_LAYOUT = (
    _DEPRECATION_NOTE + "\n"
    "# The multiarray declares a generic multi-dimensional array of a\n"
    "# particular data type.  Dimensions are ordered from outer most\n"
    "# to inner most.\n"
    "#\n"
    "# Accessors should ALWAYS be written in terms of dimension stride\n"
    "# and specified outer-most dimension first.\n"
    "#\n"
    "# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]\n"
    "#\n"
    "# A standard, 3-channel 640x480 image with interleaved color channels\n"
    "# would be specified as:\n"
    "#\n"
    '# dim[0].label  = "height"\n'
    "# dim[0].size   = 480\n"
    "# dim[0].stride = 3*640*480 = 921600  (note dim[0] stride is just size of image)\n"
    '# dim[1].label  = "width"\n'
    "# dim[1].size   = 640\n"
    "# dim[1].stride = 3*640 = 1920\n"
    '# dim[2].label  = "channel"\n'
    "# dim[2].size   = 3\n"
    "# dim[2].stride = 3\n"
    "#\n"
    "# multiarray(i,j,k) refers to the ith row, jth column, and kth channel.\n"
    "\n"
    "MultiArrayDimension[] dim # Array of dimension properties\n"
    "uint32 data_offset        # padding bytes at front of data\n"
)
_MULTI_ARRAY_DIMENSION = (
    _DEPRECATION_NOTE + "\n"
    "string label   # label of given dimension\n"
    "uint32 size    # size of given dimension (in type units)\n"
    "uint32 stride  # stride of given dimension\n"
)
_ROS2_SEPARATOR = "=" * 80 + "\n"

#: ``std_msgs/msg/Float64MultiArray`` with its dependencies, in the concatenated
#: ``ros2msg`` form that rosbag2 writes and ``mcap_ros2`` parses.
ROS2_SCHEMA_TEXT = (
    _FLOAT64_MULTI_ARRAY
    + _ROS2_SEPARATOR
    + "MSG: std_msgs/MultiArrayLayout\n"
    + _MULTI_ARRAY_LAYOUT
    + _ROS2_SEPARATOR
    + "MSG: std_msgs/MultiArrayDimension\n"
    + _MULTI_ARRAY_DIMENSION
)

#: JSON Schema of the ``json`` encoding's messages.
JSON_SCHEMA = {
    "type": "object",
    "properties": {"data": {"type": "array", "items": {"type": "number"}}},
    "required": ["data"],
}


def protobuf_file_descriptor_set() -> bytes:
    """Serialized ``FileDescriptorSet`` of ``confaudit/vector.proto``, built at run time.

    No ``protoc`` is needed: the descriptor is assembled field by field. In proto3 a
    ``repeated double`` is packed unless the file says otherwise.
    """
    fds = descriptor_pb2.FileDescriptorSet()
    f = fds.file.add()
    f.name = PROTO_FILE
    f.package = "confaudit"
    f.syntax = "proto3"
    msg = f.message_type.add()
    msg.name = "Vector"
    field = msg.field.add()
    field.name = "data"
    field.number = 1
    field.label = descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED
    field.type = descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
    field.json_name = "data"
    return bytes(fds.SerializeToString(deterministic=True))


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _rows_le(rows: FloatArray) -> FloatArray:
    arr = np.ascontiguousarray(rows, dtype="<f8")
    if arr.ndim != 2:
        raise ValueError(f"expected a (samples, n) array, got shape {arr.shape}")
    return arr


def protobuf_prefix(n: int) -> bytes:
    """Bytes before the values in a ``confaudit.Vector`` of ``n`` doubles (packed field 1)."""
    return b"\x0a" + _varint(8 * n) if n else b""


def cdr_prefix(n: int) -> bytes:
    """Bytes before the values in a CDR ``std_msgs/msg/Float64MultiArray`` of ``n`` doubles.

    Encapsulation header ``00 01 00 00``; ``layout.dim`` (empty sequence, length 0);
    ``layout.data_offset`` = 0; ``data`` length ``n``; then, because CDR aligns each float64
    to 8 bytes counted from the end of the header, 4 bytes of zero padding (none when there
    is no element): ``20 + 8 n`` bytes in all for ``n >= 1``.
    """
    head = b"\x00\x01\x00\x00" + np.array([0, 0, n], dtype="<u4").tobytes()
    return head + b"\x00" * 4 if n else head


def _packed(prefixes: list[bytes], arrays: list[FloatArray]) -> list[bytes]:
    """Payloads ``prefix_j + row_i(array_j)`` for each row ``i``, then each array ``j``.

    Each array's payloads are laid out as the rows of one byte matrix (one numpy copy)
    and turned into ``bytes`` objects by viewing each row as one fixed-size void item
    (void items keep trailing zero bytes, unlike ``S`` strings); the lists are then
    interleaved by extended-slice assignment. No Python-level loop per payload.
    """
    count = arrays[0].shape[0]
    k = len(arrays)
    out: list[bytes] = [b""] * (count * k)
    for j, (p, a) in enumerate(zip(prefixes, arrays, strict=True)):
        width = len(p) + 8 * a.shape[1]
        if width == 0:
            continue  # an empty protobuf vector: empty payloads, already in place
        buf = np.empty((count, width), dtype=np.uint8)
        buf[:, : len(p)] = np.frombuffer(p, dtype=np.uint8)
        buf[:, len(p) :] = a.view(np.uint8).reshape(count, 8 * a.shape[1])
        out[j::k] = buf.view(f"V{width}").ravel().tolist()
    return out


def encode_protobuf(rows: FloatArray) -> list[bytes]:
    """``confaudit.Vector`` payloads: ``0x0A, varint(8n), n little-endian float64``.

    An empty vector serializes to an empty payload, as ``SerializeToString()`` does.
    """
    arr = _rows_le(rows)
    return _packed([protobuf_prefix(arr.shape[1])], [arr])


def encode_cdr(rows: FloatArray) -> list[bytes]:
    """``std_msgs/msg/Float64MultiArray`` payloads in little-endian CDR (see :func:`cdr_prefix`)."""
    arr = _rows_le(rows)
    return _packed([cdr_prefix(arr.shape[1])], [arr])


def encode_json(rows: FloatArray) -> list[bytes]:
    """``{"data": [v0, v1, ...]}`` payloads, floats written by ``repr`` (round-trip exact).

    Byte for byte what ``json.dumps({"data": list(row)})`` writes for finite values.
    """
    arr = _rows_le(rows)
    if not np.all(np.isfinite(arr)):
        raise ValueError("JSON cannot carry NaN or infinity")
    return [('{"data": [' + ", ".join(map(repr, row)) + "]}").encode() for row in arr.tolist()]


@dataclass(frozen=True)
class ChannelEncoding:
    """Everything a writer needs for one encoding: schema record, message encoding, encoder.

    ``max_payload(n)`` bounds the payload size of an ``n``-vector (used to keep chunks
    under their size limit).
    """

    encoding: Encoding
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    profile: str
    encode: Callable[[FloatArray], list[bytes]]
    max_payload: Callable[[int], int]
    prefix: Callable[[int], bytes] | None = None

    def encode_interleaved(self, arrays: Sequence[FloatArray]) -> list[bytes]:
        """Payloads of row 0 of every array in turn, then row 1, ... (the log's order).

        Fixed-layout encodings (protobuf, CDR: a prefix and the raw values) are cut from
        one buffer; JSON is encoded per array and interleaved.
        """
        rows = [_rows_le(a) for a in arrays]
        if self.prefix is not None:
            return _packed([self.prefix(a.shape[1]) for a in rows], rows)
        return [p for group in zip(*(self.encode(a) for a in rows), strict=True) for p in group]


def channel_encoding(encoding: Encoding) -> ChannelEncoding:
    """The :class:`ChannelEncoding` of ``encoding`` (schema names as LOG_LAYOUT pins them)."""
    if encoding is Encoding.PROTOBUF:
        return ChannelEncoding(
            encoding,
            PROTO_MESSAGE,
            "protobuf",
            protobuf_file_descriptor_set(),
            "protobuf",
            "",
            encode_protobuf,
            lambda n: len(protobuf_prefix(n)) + 8 * n,
            protobuf_prefix,
        )
    if encoding is Encoding.ROS2:
        return ChannelEncoding(
            encoding,
            ROS2_DATATYPE,
            "ros2msg",
            ROS2_SCHEMA_TEXT.encode(),
            "cdr",
            "ros2",
            encode_cdr,
            lambda n: len(cdr_prefix(n)) + 8 * n,
            cdr_prefix,
        )
    if encoding is Encoding.JSON:
        return ChannelEncoding(
            encoding,
            PROTO_MESSAGE,
            "jsonschema",
            json.dumps(JSON_SCHEMA).encode(),
            "json",
            "",
            encode_json,
            # repr of a float64 has at most 24 characters; ", " between values.
            lambda n: len('{"data": []}') + 26 * n,
        )
    raise ValueError(f"unknown encoding {encoding!r}")
