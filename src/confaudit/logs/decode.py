"""Decode one topic's messages into ``(log_time, vector)`` arrays, fast path first.

For every channel of the topic the field is resolved against the schema
(:mod:`confaudit.logs.fields`). If the field has a fixed layout, every recovered chunk's
payloads go through the numba parsers of :mod:`confaudit.logs.fastpath`; if a single
payload deviates from the layout, the whole channel is decoded again with the ``mcap``
library decoders (``mcap_protobuf``, ``rosbags``' CDR deserialiser, :mod:`json`), so both paths always give
the same arrays. Messages that the library cannot decode, or whose field is not numeric,
are counted and left out (they become missing samples).
"""

from __future__ import annotations

import collections
import contextlib
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders

from confaudit.errors import LogError
from confaudit.logs import fastpath, fields, stamps
from confaudit.logs.fastpath import F64Array, I64Array
from confaudit.logs.logdata import Clock
from confaudit.logs.records import ChannelRecord
from confaudit.logs.salvage import Scan

Decoder = Callable[[bytes], Any]


@dataclass(frozen=True, eq=False)
class Series:
    """The decoded messages of one topic, in file order.

    Attributes
    ----------
    times
        Time (ns) of each decoded message on the chosen clock (``log_time`` by default).
    values
        ``(messages, n)`` float64.
    undecodable
        Messages left out because they could not be decoded or held no numbers there.
    fast
        True when every channel of the topic went through the fast path.
    field_inferred
        No field was named: :mod:`.fields` chose it from the schema.
    labels, units
        One per column: the channel metadata's ``labels``/``units`` (docs/log-layout.md)
        when they fit, else the field's name (``temperature``; ``y[0]``, ``y[1]`` for the
        ``data`` of ``/plant/y``) and the unit of a known ROS message (else ``""``).
    """

    topic: str
    field: str
    times: I64Array
    values: F64Array
    undecodable: int
    fast: bool
    schema: str
    field_inferred: bool = False
    labels: tuple[str, ...] = ()
    units: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class _Piece:
    block: int
    index: I64Array


def topic_channels(scan: Scan, topic: str) -> list[ChannelRecord]:
    """The channels on ``topic`` (a topic may have several), by id."""
    return sorted((c for c in scan.channels.values() if c.topic == topic), key=lambda c: c.id)


def decode_topic(
    scan: Scan,
    topic: str,
    field: str | None,
    *,
    allow_fast: bool = True,
    clock: Clock = "log",
) -> Series:
    """Decode every recovered message of ``topic`` at ``field`` (None: the default field).

    ``clock`` chooses the times of the series: each message's ``log_time``, its
    ``publish_time`` (MCAP only: a ROS bag stores one time per message), or the
    ``header.stamp`` inside it (:mod:`.stamps`); a message whose stamp cannot be read is
    left out like an undecodable one.

    Raises
    ------
    LogError
        Unknown encoding, unusable schema, a field that is missing, ambiguous or not
        numeric, messages whose vectors differ in length, or a clock the log lacks.
    """
    if clock == "publish" and scan.container != "mcap":
        raise LogError(
            f"a ROS bag stores one time per message (when it was recorded), no publish "
            f"time: align {topic} on its log time or its header stamp",
            parameter="clock",
        )
    channels = topic_channels(scan, topic)
    if not channels:
        raise LogError(f"topic {topic} is not in the log")
    keys: list[I64Array] = []
    times: list[I64Array] = []
    values: list[F64Array] = []
    undecodable = 0
    fast = clock != "header"
    names: list[str] = []
    plan_name = field or ""
    for channel in channels:
        pieces = _pieces(scan, channel.id)
        kind, decoder, plan, schema = _codec(scan, channel, field, pieces)
        names.append(schema)
        plan_name = plan.name
        got: F64Array | None = None
        if allow_fast and plan.fast is not None and clock != "header":
            got = _fast(scan, pieces, plan)
        bad = np.zeros(0, bool)
        if got is None:
            got, bad = _library(scan, pieces, plan, kind, decoder, topic)
            fast = False
        key = np.concatenate(
            [p.block * (1 << 32) + p.index for p in pieces] or [np.zeros(0, np.int64)]
        )
        t = _times(scan, pieces, clock)
        if clock == "header":
            t, missing = _stamps(scan, pieces, kind, decoder, topic, schema)
            got = got[~missing[~bad]] if bad.size else got[~missing]
            bad = (bad if bad.size else np.zeros(missing.size, bool)) | missing
        if bad.any():
            undecodable += int(bad.sum())
            key, t = key[~bad], t[~bad]
        keys.append(key)
        times.append(t)
        values.append(got)
    per_message = [w for v in values for w in [v.shape[1]] * v.shape[0]]
    width = majority_width(per_message)
    for i, v in enumerate(values):
        if v.shape[0] and v.shape[1] != width:
            # a whole channel of the topic with another length: its messages are missing
            undecodable += int(v.shape[0])
            values[i] = np.zeros((0, width))
            keys[i], times[i] = keys[i][:0], times[i][:0]
    all_values = np.concatenate([v.reshape(v.shape[0], width) for v in values])
    all_times = np.concatenate(times)
    if len(channels) > 1:  # one channel is in file order already
        order = np.argsort(np.concatenate(keys), kind="stable")
        all_values, all_times = all_values[order], all_times[order]
    labels, units = component_names(channels, topic, plan_name, width, names)
    return Series(
        topic=topic,
        field=plan_name,
        labels=labels,
        units=units,
        times=all_times,
        values=np.ascontiguousarray(all_values, dtype=np.float64),
        undecodable=undecodable,
        fast=fast,
        schema=", ".join(sorted(set(names))),
        field_inferred=field is None,
    )


#: Units of the lone fields of ROS sensor messages (their definitions' comments).
_KNOWN_UNITS = {
    ("sensor_msgs/msg/Temperature", "temperature"): "°C",
    ("sensor_msgs/msg/FluidPressure", "fluid_pressure"): "Pa",
    ("sensor_msgs/msg/Illuminance", "illuminance"): "lx",
}


def component_names(
    channels: list[ChannelRecord], topic: str, field: str, width: int, schemas: list[str]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The labels and units of a topic's columns (see :class:`Series`)."""
    meta = channels[0].metadata if channels else {}
    labels = _string_list(meta.get("labels"), width)
    units = _string_list(meta.get("units"), width)
    if labels is None:
        base = topic.rstrip("/").rsplit("/", 1)[-1] if field == "data" else field
        base = base or field
        labels = (base,) if width == 1 else tuple(f"{base}[{i}]" for i in range(width))
    if units is None:
        known = {_KNOWN_UNITS.get((_ros2_type(s), field)) for s in schemas}
        unit = known.pop() if len(known) == 1 else None
        units = tuple([unit or ""] * width)
    return labels, units


def _ros2_type(name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` as ``pkg/msg/Name``."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) in (2, 3) else name


def _string_list(text: str | None, width: int) -> tuple[str, ...] | None:
    if text is None:
        return None
    try:
        value = json.loads(text)
    except (ValueError, RecursionError):
        return None
    if isinstance(value, list) and len(value) == width and all(isinstance(v, str) for v in value):
        return tuple(value)
    return None


def _times(scan: Scan, pieces: list[_Piece], clock: Clock) -> I64Array:
    """``log_time`` of each message of ``pieces``, or (``publish``) its ``publish_time``."""
    if clock != "publish":
        return np.concatenate(
            [scan.blocks[p.block].table.log_time[p.index] for p in pieces]
            or [np.zeros(0, np.int64)]
        )
    out = []
    for p in pieces:
        block = scan.blocks[p.block]
        # the Message record's publish_time is the u64 just before its payload
        at = block.table.offset[p.index][:, None] - 8 + np.arange(8)
        out.append(block.buf[at].copy().view("<u8").reshape(-1).astype(np.int64))
    return np.concatenate(out or [np.zeros(0, np.int64)])


def _stamps(
    scan: Scan,
    pieces: list[_Piece],
    kind: fields.Kind,
    decoder: Decoder,
    topic: str,
    schema: str,
) -> tuple[I64Array, np.ndarray]:
    """The ``header.stamp`` (ns) of each message and which could not be read."""
    times: list[int] = []
    missing: list[bool] = []
    seen_message = False
    for piece in pieces:
        for j in range(piece.index.shape[0]):
            try:
                message = decoder(_payload(scan, piece, j))
            except fields.DECODE_ERRORS:
                times.append(0)
                missing.append(True)
                continue
            ns = stamps.stamp_ns(message, kind)
            if ns is None and not seen_message:
                raise LogError(
                    f"topic {topic} ({schema}): its messages have no header.stamp (nor a "
                    "timestamp field): align it on its log time or publish time",
                    parameter="clock",
                )
            seen_message = True
            times.append(0 if ns is None else ns)
            missing.append(ns is None)
    return np.array(times, np.int64), np.array(missing, bool)


def _pieces(scan: Scan, channel_id: int) -> list[_Piece]:
    out = []
    for i, block in enumerate(scan.blocks):
        idx = np.flatnonzero(block.table.channel == channel_id)
        if idx.size:
            out.append(_Piece(i, idx.astype(np.int64, copy=False)))
    return out


def _payload(scan: Scan, piece: _Piece, j: int) -> bytes:
    table = scan.blocks[piece.block].table
    start = int(table.offset[piece.index[j]])
    return scan.blocks[piece.block].buf[start : start + int(table.length[piece.index[j]])].tobytes()


def _codec(
    scan: Scan, channel: ChannelRecord, field: str | None, pieces: list[_Piece]
) -> tuple[fields.Kind, Decoder, fields.FieldPlan, str]:
    """Decoder and field plan of one channel."""
    topic = channel.topic
    schema = scan.schemas.get(channel.schema_id) if channel.schema_id else None
    if channel.schema_id and schema is None:
        raise LogError(f"topic {topic}: its schema (id {channel.schema_id}) was not recovered")
    enc = channel.message_encoding
    record = (
        Schema(id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data)
        if schema
        else None
    )
    name = schema.name if schema else "no schema"
    if enc == "protobuf" and schema is not None and schema.encoding == "protobuf":
        pb = _library_call(topic, name, lambda: ProtobufDecoders().decoder_for(enc, record))
        descriptor = _library_call(topic, name, lambda: pb(b"").DESCRIPTOR)
        return "protobuf", pb, fields.protobuf_plan(topic, name, descriptor, field), name
    if enc == "cdr" and schema is not None and schema.encoding == "ros2msg":
        try:
            text = schema.data.decode("utf-8")
        except UnicodeDecodeError:
            raise LogError(f"topic {topic}: schema {name} is not UTF-8 text") from None
        ros = _library_call(topic, name, lambda: fields.ros2_text_decoder(topic, name, text))
        return "ros2", ros, fields.ros2_plan(topic, name, text, field), name
    if enc == "json" and (schema is None or schema.encoding in ("jsonschema", "")):
        first = _first_json(scan, pieces) if field is None else None
        data = schema.data if schema is not None and schema.encoding == "jsonschema" else None
        return "json", json.loads, fields.json_plan(topic, data, first, field), name
    schema_enc = schema.encoding if schema else "none"
    raise LogError(
        f"topic {topic}: message encoding {enc!r} with schema encoding {schema_enc!r} is not "
        "supported (ROS 2 cdr, protobuf or json)"
    )


def _library_call(topic: str, name: str, call: Callable[[], Any]) -> Any:
    """A schema step done by the ``mcap`` decoders; their failures become one LogError."""
    try:
        # The ROS 2 definition parser prints its complaints: they go into the error.
        with contextlib.redirect_stderr(io.StringIO()):
            result = call()
    except fields.DECODE_ERRORS as exc:
        raise LogError(
            f"topic {topic}: schema {name} unusable ({type(exc).__name__}: {exc})"
        ) from None
    if result is None:
        raise LogError(f"topic {topic}: no decoder for schema {name}")
    return result


def _first_json(scan: Scan, pieces: list[_Piece]) -> Any:
    for piece in pieces:
        for j in range(piece.index.shape[0]):
            try:
                return json.loads(_payload(scan, piece, j))
            except (ValueError, RecursionError):
                continue
    return None


def _fast(scan: Scan, pieces: list[_Piece], plan: fields.FieldPlan) -> F64Array | None:
    out: list[F64Array] = []
    for piece in pieces:
        block = scan.blocks[piece.block]
        off = block.table.offset[piece.index]
        ln = block.table.length[piece.index]
        got: F64Array | None
        if plan.fast == "protobuf-packed":
            got = fastpath.decode_protobuf_packed(block.buf, off, ln, plan.field_number)
        elif plan.fast == "cdr-float64-multiarray":
            got = fastpath.decode_cdr_float64_multiarray(block.buf, off, ln)
        else:
            got = fastpath.decode_json_array(block.buf, off, ln, plan.path[0])
        if got is None or (out and got.shape[1] != out[0].shape[1]):
            return None
        out.append(got)
    if not out:
        return np.zeros((0, 0))
    return np.concatenate(out)


def _library(
    scan: Scan,
    pieces: list[_Piece],
    plan: fields.FieldPlan,
    kind: fields.Kind,
    decoder: Decoder,
    topic: str,
    widths: set[int] | None = None,
) -> tuple[F64Array, np.ndarray]:
    """The values of the messages of ``pieces`` that decode with the majority width, and
    which did not (``widths``, if given, receives every width decoded)."""
    decoded: list[list[float] | None] = []
    for piece in pieces:
        for j in range(piece.index.shape[0]):
            try:
                got = fields.extract(decoder(_payload(scan, piece, j)), plan, kind)
            except fields.DECODE_ERRORS:
                got = None
            decoded.append(got)
    # A message whose vector is empty or of another length than most is damaged, not a
    # reason to refuse the log: it becomes a missing sample like an undecodable one.
    lengths = [len(g) for g in decoded if g is not None]
    if widths is not None:
        widths.update(lengths)
    width = majority_width(lengths)
    bad = [g is None or len(g) != width for g in decoded]
    rows = [g for g, b in zip(decoded, bad, strict=True) if not b]
    values = np.array(rows, dtype=np.float64).reshape(len(rows), width)
    return values, np.array(bad, dtype=bool)


def majority_width(widths: list[int]) -> int:
    """The most common non-zero vector length (the first such on a tie; 0 when none)."""
    counts = collections.Counter(w for w in widths if w)
    return counts.most_common(1)[0][0] if counts else (0 if not widths else widths[0])
