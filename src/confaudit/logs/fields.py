"""Which numbers of a decoded message to read: dotted field paths and their fast layouts.

A field is a dotted path into the decoded message. Without one, the default is the only
repeated floating-point field (searched through singular sub-messages), which is ``data``
for ``Float64MultiArray`` and for confaudit's ``Vector``; a message without one gives its
lone scalar floating-point field, ``variance``/``*covariance`` fields aside (``data`` of
``std_msgs/Float64``, ``temperature`` of ``sensor_msgs/Temperature``). A named field may
also be a scalar number (read as a vector of one). Types come from the schema (protobuf descriptor,
``ros2msg`` text, JSON Schema); a JSON channel without a usable schema is resolved on its
first decodable message.

Schemas are parsed, never executed: protobuf descriptors go through the descriptor pool
(no generated code is imported), ROS 2 ``.msg`` text by ``rosbags``' type system
(:func:`rosbags.typesys.get_types_from_msg`), which also decodes its CDR payloads.
"""

from __future__ import annotations

import functools
import json
import struct
import threading
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from google.protobuf import descriptor as pb_descriptor
from google.protobuf import message as pb_message
from google.protobuf.descriptor import FieldDescriptor
from mcap.exceptions import McapError

from confaudit.errors import LogError
from confaudit.limits import check_definition
from confaudit.logs.suggest import did_you_mean

#: Exceptions the library decoders raise on bad schemas or payloads (none is a bug of ours).
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    McapError,
    pb_message.Error,  # DecodeError and kin
    pb_descriptor.Error,
    AssertionError,  # protobuf's descriptor pool on conflicting definitions
    ValueError,
    TypeError,
    KeyError,
    IndexError,
    AttributeError,
    struct.error,
    ArithmeticError,
    RuntimeError,
)

Kind = Literal["protobuf", "ros2", "json"]
FastLayout = Literal["protobuf-packed", "cdr-float64-multiarray", "json-array"]

_MAX_DEPTH = 8
_ROS2_NUMERIC = frozenset(
    {
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
    }
)
_ROS2_PRIMITIVE = _ROS2_NUMERIC | {"bool", "string", "wstring"}
_ROS2_FLOAT = frozenset({"float32", "float64"})
_PB_FLOAT = frozenset({FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT})
_PB_NOT_NUMERIC = frozenset(
    {
        FieldDescriptor.TYPE_MESSAGE,
        FieldDescriptor.TYPE_GROUP,
        FieldDescriptor.TYPE_STRING,
        FieldDescriptor.TYPE_BYTES,
        FieldDescriptor.TYPE_BOOL,
        FieldDescriptor.TYPE_ENUM,
    }
)
_FLOAT64_MULTIARRAY = ("std_msgs/Float64MultiArray", "std_msgs/msg/Float64MultiArray")


@dataclass(frozen=True)
class FieldPlan:
    """A resolved field: its path, whether it is repeated, and a fast layout if one fits."""

    path: tuple[str, ...]
    repeated: bool
    fast: FastLayout | None = None
    field_number: int = 0

    @property
    def name(self) -> str:
        return ".".join(self.path)


def _split(field: str) -> tuple[str, ...]:
    parts = tuple(field.split("."))
    if not all(parts):
        raise LogError(f"field {field!r} is not a dotted path")
    return parts


def _is_uncertainty(name: str) -> bool:
    """``variance``, ``*_covariance``: how sure a sensor is, not what it measured."""
    return name == "variance" or name.endswith("covariance")


#: Field names a message lists at most (a definition may have 10,000 fields).
_LISTED = 12


def _listed(paths: list[tuple[str, ...]]) -> str:
    """The first :data:`_LISTED` field paths, and how many more there are."""
    shown = ", ".join(".".join(c) for c in paths[:_LISTED])
    return shown + (f" and {len(paths) - _LISTED} more" if len(paths) > _LISTED else "")


def _choose(
    topic: str,
    schema: str,
    candidates: list[tuple[str, ...]],
    scalars: list[tuple[str, ...]] | None = None,
) -> tuple[str, ...]:
    """The only repeated float field; without one, the lone scalar float field (its
    ``variance`` aside: ``std_msgs/Float64.data``, ``sensor_msgs/Temperature.temperature``)."""
    if len(candidates) == 1:
        return candidates[0]
    lone = [c for c in scalars or [] if not _is_uncertainty(c[-1])]
    if not candidates and len(lone) == 1:
        return lone[0]
    if not candidates:
        if lone:
            names = _listed(lone)
            raise LogError(
                f"topic {topic} ({schema}): no repeated floating-point field and several "
                f"scalar ones ({names}); name one as {topic}:FIELD"
            )
        raise LogError(
            f"topic {topic} ({schema}): no repeated floating-point field and no lone scalar "
            f"one; name one as {topic}:FIELD"
        )
    # what a sensor measured before how sure it is: sensor_msgs/Imu has three covariance
    # arrays but its readings are the scalars (angular_velocity.x, ...)
    measured = [c for c in candidates if not _is_uncertainty(c[-1])] + lone
    names = _listed(measured or candidates)
    raise LogError(
        f"topic {topic} ({schema}): several repeated floating-point fields; name one "
        f"as {topic}:FIELD (numeric fields: {names})"
    )


# -- protobuf -----------------------------------------------------------------------------


def protobuf_plan(topic: str, schema: str, descriptor: Any, field: str | None) -> FieldPlan:
    """Resolve ``field`` against a protobuf message descriptor."""
    if field is None:
        found: list[tuple[str, ...]] = []
        scalars: list[tuple[str, ...]] = []
        _pb_search(descriptor, (), found, scalars, 0)
        path = _choose(topic, schema, found, scalars)
    else:
        path = _split(field)
    desc = descriptor
    f = None
    for depth, part in enumerate(path):
        f = desc.fields_by_name.get(part)
        if f is None:
            names = _listed([(x.name,) for x in desc.fields]) or "none"
            hint = did_you_mean(part, [x.name for x in desc.fields])
            raise LogError(
                f"topic {topic} ({schema}): no field {'.'.join(path[: depth + 1])!r}{hint} "
                f"(fields there: {names})"
            )
        if depth < len(path) - 1:
            if f.type != FieldDescriptor.TYPE_MESSAGE or f.is_repeated:
                raise LogError(
                    f"topic {topic} ({schema}): field {'.'.join(path[: depth + 1])!r} is not "
                    "a single sub-message"
                )
            desc = f.message_type
    assert f is not None
    if f.type in _PB_NOT_NUMERIC:
        raise LogError(f"topic {topic} ({schema}): field {'.'.join(path)!r} is not numeric")
    fast: FastLayout | None = None
    if (
        len(path) == 1
        and len(descriptor.fields) == 1
        and f.type == FieldDescriptor.TYPE_DOUBLE
        and f.is_repeated
        and f.is_packed
    ):
        fast = "protobuf-packed"
    return FieldPlan(path, bool(f.is_repeated), fast, int(f.number))


def _pb_search(
    desc: Any,
    prefix: tuple[str, ...],
    found: list[tuple[str, ...]],
    scalars: list[tuple[str, ...]],
    depth: int,
) -> None:
    for f in desc.fields:
        if f.type in _PB_FLOAT:
            (found if f.is_repeated else scalars).append((*prefix, f.name))
        elif f.type == FieldDescriptor.TYPE_MESSAGE and not f.is_repeated and depth < _MAX_DEPTH:
            _pb_search(f.message_type, (*prefix, f.name), found, scalars, depth + 1)


# -- ROS 2 ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Ros2Field:
    type: str  # primitive name or "pkg/Name"
    array: bool
    name: str


def ros2_types(topic: str, schema_name: str, text: str) -> tuple[str, dict[str, Any]]:
    """The types of concatenated ``ros2msg`` text, parsed by ``rosbags``: the main type's
    name (``pkg/msg/Name``) and every definition (``rosbags``' typesdict).

    Raises
    ------
    LogError
        Text that is no message definition.
    """
    from rosbags.typesys import TypesysError

    name = _msg_name(schema_name)
    check_definition(text, f"topic {topic}: schema {schema_name}")
    try:
        types = dict(_parsed(name, text))
    except (TypesysError, RecursionError, ValueError, KeyError, IndexError) as exc:
        raise LogError(
            f"topic {topic}: schema {schema_name} unusable ({type(exc).__name__}: "
            f"{_first_line(str(exc))})"
        ) from None
    main = next(iter(types), name)
    return main, types


#: Definitions kept parsed: the topics of a log share a few, and parsing one is linear but
#: slow (``rosbags``' parser and generated classes: seconds for 10,000 fields).
_PARSED_KEPT = 32


@functools.lru_cache(maxsize=_PARSED_KEPT)
def _parsed(name: str, text: str) -> tuple[tuple[str, Any], ...]:
    """``rosbags``' types of ``text`` (its failures raised, never kept)."""
    from rosbags.typesys import get_types_from_msg

    return tuple(get_types_from_msg(text, name).items())


def _msg_name(schema_name: str) -> str:
    """A schema's name as ``rosbags`` takes it (``pkg/msg/Name``)."""
    parts = [p for p in schema_name.replace(".", "/").split("/") if p]
    if len(parts) >= 3:
        return "/".join(parts)
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return f"unnamed/msg/{parts[0] if parts else 'Message'}"


def _first_line(text: str) -> str:
    lines = text.strip().splitlines()
    return lines[0] if lines else text


def ros2_decoder(main: str, types: dict[str, Any]) -> Any:
    """A decoder of the CDR payloads of type ``main`` (``rosbags``' deserialiser); its
    failures on a payload are :class:`ValueError` (one of :data:`DECODE_ERRORS`)."""
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, TypesysError, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        store.register(types)
    except TypesysError as exc:  # definitions that contradict each other
        raise ValueError(str(exc)) from None

    def decode(raw: bytes) -> Any:
        try:
            return store.deserialize_cdr(raw, main)
        except (SerdeError, TypesysError) as exc:
            raise ValueError(str(exc)) from None

    return decode


def ros2_text_decoder(topic: str, schema_name: str, text: str) -> Any:
    """:func:`ros2_decoder` of the main type of ``text`` (:func:`ros2_types`), built once
    per definition: registering a type generates its classes (seconds for 10,000 fields),
    and the topics of a log share their definitions. The typestore is only read after.

    Raises
    ------
    LogError
        As :func:`ros2_types`.
    ValueError
        Definitions that contradict each other.
    """
    main, types = ros2_types(topic, schema_name, text)
    return _text_decoder(main, text, types)


def _text_decoder(main: str, text: str, types: dict[str, Any]) -> Any:
    key = (main, text)
    with _DECODERS_LOCK:  # decoders are built on the reader's worker threads too
        found = _DECODERS.get(key)
        if found is None:
            found = ros2_decoder(main, types)
            if len(_DECODERS) >= _PARSED_KEPT:
                _DECODERS.pop(next(iter(_DECODERS)))
            _DECODERS[key] = found
    return found


#: :func:`ros2_text_decoder`'s decoders by (main type, definition text), oldest first.
_DECODERS: dict[tuple[str, str], Any] = {}
_DECODERS_LOCK = threading.Lock()


def ros2_definitions(
    schema_name: str, text: str, topic: str = "?"
) -> tuple[str, dict[str, list[_Ros2Field]]]:
    """Parse concatenated ``ros2msg`` text; return the main type's key and all definitions
    (keys ``pkg/Name``)."""
    main, types = ros2_types(topic, schema_name, text)
    defs = {
        _ros2_key(name, ""): [_ros2_field(f, desc) for f, desc in fields]
        for name, (_consts, fields) in types.items()
    }
    return _ros2_key(main, ""), defs


def _ros2_field(name: str, desc: Any, array: bool = False) -> _Ros2Field:
    """One field of a ``rosbags`` definition (node type 1 a primitive, 2 a message, 3 a
    fixed array, 4 a sequence)."""
    node, rest = desc
    kind = int(node)
    if kind == 1:
        return _Ros2Field(str(rest[0]), array, name)
    if kind == 2:
        return _Ros2Field(_ros2_key(str(rest), ""), array, name)
    return _ros2_field(name, rest[0], True)


def _ros2_key(name: str, pkg: str) -> str:
    if name == "Header":
        return "std_msgs/Header"
    parts = name.split("/")
    if len(parts) == 1:
        return f"{pkg}/{name}"
    return f"{parts[0]}/{parts[-1]}"


def ros2_plan(topic: str, schema_name: str, text: str, field: str | None) -> FieldPlan:
    """Resolve ``field`` against a ROS 2 message definition."""
    if not text.strip():
        # an empty schema: an old .db3 stores no definitions (no message_definitions
        # table) and the reader found no standard type of this name to stand in
        raise LogError(
            f"topic {topic} ({schema_name}): the log holds no definition of its type (an old "
            "ROS 2 bag without a message_definitions table stores none, and it is no "
            "standard type rosbags knows): its fields cannot be read"
        )
    main, defs = ros2_definitions(schema_name, text, topic)
    if main not in defs:
        raise LogError(f"topic {topic}: schema {schema_name} defines no fields")
    if field is None:
        found: list[tuple[str, ...]] = []
        scalars: list[tuple[str, ...]] = []
        _ros2_search(defs, main, (), found, scalars, 0)
        path = _choose(topic, schema_name, found, scalars)
    else:
        path = _split(field)
    fields = defs[main]
    f = None
    for depth, part in enumerate(path):
        f = next((x for x in fields if x.name == part), None)
        if f is None:
            names = _listed([(x.name,) for x in fields]) or "none"
            hint = did_you_mean(part, [x.name for x in fields])
            raise LogError(
                f"topic {topic} ({schema_name}): no field {'.'.join(path[: depth + 1])!r}{hint} "
                f"(fields there: {names})"
            )
        if depth < len(path) - 1:
            if f.type in _ROS2_PRIMITIVE or f.array or f.type not in defs:
                raise LogError(
                    f"topic {topic} ({schema_name}): field {'.'.join(path[: depth + 1])!r} is "
                    "not a single sub-message"
                )
            fields = defs[f.type]
    assert f is not None
    if f.type not in _ROS2_NUMERIC:
        raise LogError(f"topic {topic} ({schema_name}): field {'.'.join(path)!r} is not numeric")
    fast: FastLayout | None = None
    if (
        schema_name in _FLOAT64_MULTIARRAY
        and path == ("data",)
        and _is_standard_multiarray(defs, main)
    ):
        fast = "cdr-float64-multiarray"
    return FieldPlan(path, f.array, fast)


def _is_standard_multiarray(defs: dict[str, list[_Ros2Field]], main: str) -> bool:
    top = defs[main]
    layout = defs.get("std_msgs/MultiArrayLayout", [])
    return top == [
        _Ros2Field("std_msgs/MultiArrayLayout", False, "layout"),
        _Ros2Field("float64", True, "data"),
    ] and layout == [
        _Ros2Field("std_msgs/MultiArrayDimension", True, "dim"),
        _Ros2Field("uint32", False, "data_offset"),
    ]


def _ros2_search(
    defs: dict[str, list[_Ros2Field]],
    key: str,
    prefix: tuple[str, ...],
    found: list[tuple[str, ...]],
    scalars: list[tuple[str, ...]],
    depth: int,
) -> None:
    for f in defs.get(key, []):
        if f.type in _ROS2_FLOAT:
            (found if f.array else scalars).append((*prefix, f.name))
        elif f.type not in _ROS2_PRIMITIVE and not f.array and depth < _MAX_DEPTH:
            _ros2_search(defs, f.type, (*prefix, f.name), found, scalars, depth + 1)


# -- JSON -------------------------------------------------------------------------------------


def json_plan(topic: str, schema: bytes | None, first: Any, field: str | None) -> FieldPlan:
    """Resolve ``field`` against a JSON Schema, else against the first decoded message."""
    props: dict[str, Any] | None = None
    if schema:
        try:
            doc = json.loads(schema)
        except (ValueError, RecursionError) as exc:
            raise LogError(f"topic {topic}: JSON Schema unreadable ({exc})") from None
        if isinstance(doc, dict) and isinstance(doc.get("properties"), dict):
            props = doc
    if field is None:
        found: list[tuple[str, ...]] = []
        scalars: list[tuple[str, ...]] = []
        if props is not None:
            _schema_search(props, (), found, scalars, 0)
        elif isinstance(first, dict):
            _value_search(first, (), found, scalars, 0)
        elif first is None:
            raise LogError(
                f"topic {topic}: no message to infer a field from; name one as {topic}:FIELD"
            )
        path = _choose(topic, "json", found, scalars)
    else:
        path = _split(field)
    repeated = True
    if props is not None:
        node: Any = props
        for depth, part in enumerate(path):
            sub = node.get("properties", {}) if isinstance(node, dict) else {}
            if part not in sub:
                hint = did_you_mean(part, list(sub))
                raise LogError(
                    f"topic {topic} (JSON Schema): no field {'.'.join(path[: depth + 1])!r}"
                    f"{hint} (fields there: {', '.join(sub) or 'none'})"
                )
            node = sub[part]
        kind = node.get("type") if isinstance(node, dict) else None
        if kind in ("number", "integer"):
            repeated = False
        elif kind not in ("array", None):
            raise LogError(f"topic {topic} (JSON Schema): field {'.'.join(path)!r} is not numeric")
    fast: FastLayout | None = "json-array" if len(path) == 1 and repeated else None
    return FieldPlan(path, repeated, fast)


def _schema_search(
    node: dict[str, Any],
    prefix: tuple[str, ...],
    found: list[tuple[str, ...]],
    scalars: list[tuple[str, ...]],
    depth: int,
) -> None:
    props = node.get("properties")
    if not isinstance(props, dict):
        return
    for name, sub in props.items():
        if not isinstance(sub, dict):
            continue
        items = sub.get("items")
        if sub.get("type") == "array" and isinstance(items, dict) and items.get("type") == "number":
            found.append((*prefix, name))
        elif sub.get("type") == "number":
            scalars.append((*prefix, name))
        elif sub.get("type") == "object" and depth < _MAX_DEPTH:
            _schema_search(sub, (*prefix, name), found, scalars, depth + 1)


def _value_search(
    node: dict[str, Any],
    prefix: tuple[str, ...],
    found: list[tuple[str, ...]],
    scalars: list[tuple[str, ...]],
    depth: int,
) -> None:
    for name, value in node.items():
        if isinstance(value, list) and value and all(_is_number(v) for v in value):
            found.append((*prefix, name))
        elif isinstance(value, float):
            scalars.append((*prefix, name))
        elif isinstance(value, dict) and depth < _MAX_DEPTH:
            _value_search(value, (*prefix, name), found, scalars, depth + 1)


def extract(message: Any, plan: FieldPlan, kind: Kind) -> list[float] | None:
    """The numbers at ``plan.path`` of one decoded message, or None if they are not numbers."""
    value = message
    for part in plan.path:
        if kind == "json":
            if not isinstance(value, dict) or part not in value:
                return None
            value = value[part]
        else:
            value = getattr(value, part)
    items = value if (plan.repeated or kind == "json") and not _is_number(value) else [value]
    if isinstance(items, np.ndarray) and kind == "ros2":
        items = items.tolist()  # rosbags returns primitive arrays as numpy arrays
    if isinstance(items, (bytes, bytearray, str, dict)):
        return None
    out: list[float] = []
    for v in items:
        if not _is_number(v):
            return None
        out.append(float(v))
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)
