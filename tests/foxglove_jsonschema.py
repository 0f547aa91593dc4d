# This Source Code Form is subject to the terms of the Mozilla Public License, v2.0. If a
# copy of the MPL was not distributed with this file, You can obtain one at
# http://mozilla.org/MPL/2.0/
#
# A Python port of the type dispatch of ``parseJsonSchema`` in
# packages/mcap-support/src/parseJsonSchema.ts of Lichtblick
# (https://github.com/lichtblick-suite/lichtblick, commit 66adecb99ca4363b1028c750919c9046609f5c85;
# Copyright (C) 2023-2026 BMW AG, and Copyright (C) 2021-2024 Foxglove Technologies Inc., the
# same function in the open-source Foxglove Studio tree), MPL-2.0 like its origin. Only the
# datatypes it derives and the errors it throws are ported (not the base64 post-processing),
# with the same branches in the same order, so a schema it rejects is rejected here.
"""What Foxglove-family viewers make of a JSON Schema: :func:`parse_json_schema` gives the
datatypes (``{type name: [field, ...]}``) or raises :class:`UnsupportedSchema` where the
viewer's MCAP source throws and skips the channel; :func:`plottable` is the Plot panel's
``isChartValue`` (``datum.ts``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any


class UnsupportedSchema(Exception):
    """The viewer's parser throws: the channel is skipped."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str
    is_array: bool = False
    is_complex: bool = False
    is_constant: bool = False


def _integer(schema: dict[str, Any]) -> str:
    lo, ex = schema.get("minimum"), schema.get("exclusiveMinimum")
    number = (int, float)
    nonneg = (isinstance(lo, number) and not isinstance(lo, bool) and lo >= 0) or (
        isinstance(ex, number) and not isinstance(ex, bool) and ex >= 0
    )
    return "uint32" if nonneg else "int32"


def parse_json_schema(root: dict[str, Any], root_type_name: str) -> dict[str, list[Field]]:
    datatypes: dict[str, list[Field]] = {}

    def add_fields(schema: dict[str, Any], type_name: str, key_path: list[str]) -> None:
        fields: list[Field] = []
        if schema.get("type") != "object":
            raise UnsupportedSchema(
                f'Expected "type": "object" for schema {type_name}, got '
                f"{json.dumps(schema.get('type'))}"
            )
        for name, fs in (schema.get("properties") or {}).items():
            where = ".".join([*key_path, name])
            if isinstance(fs.get("oneOf"), list):
                alts = fs["oneOf"]
                if all(
                    isinstance(a.get("const"), int | float) and not isinstance(a.get("const"), bool)
                    for a in alts
                ):
                    fields += [Field(a.get("title"), "uint32", is_constant=True) for a in alts]
                    fields.append(Field(name, "uint32"))
                    continue
                raise UnsupportedSchema(
                    f"Unsupported type for {where}: oneOf alternatives must have number values"
                )
            t = fs.get("type")
            if t == "boolean":
                fields.append(Field(name, "bool"))
            elif t == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append(Field(name, "string"))
                elif enc == "base64":
                    fields.append(Field(name, "uint8", is_array=True))
                else:
                    raise UnsupportedSchema(
                        f"Unsupported contentEncoding {json.dumps(enc)} in {where}"
                    )
            elif t == "number":
                fields.append(Field(name, "float64"))
            elif t == "integer":
                fields.append(Field(name, _integer(fs)))
            elif t == "object":
                nested = f"{type_name}.{name}"
                add_fields(fs, nested, [*key_path, name])
                fields.append(Field(name, nested, is_complex=True))
            elif t == "array":
                item = fs.get("items")
                it = item.get("type") if isinstance(item, dict) else None
                if it == "boolean":
                    fields.append(Field(name, "bool", is_array=True))
                elif it == "string":
                    if item.get("contentEncoding") is not None:  # type: ignore[union-attr]
                        raise UnsupportedSchema(
                            f"Unsupported contentEncoding for array item {where}"
                        )
                    fields.append(Field(name, "string", is_array=True))
                elif it == "number":
                    fields.append(Field(name, "float64", is_array=True))
                elif it == "integer":
                    fields.append(Field(name, _integer(item), is_array=True))  # type: ignore[arg-type]
                elif it == "object":
                    nested = f"{type_name}.{name}"
                    add_fields(item, nested, [*key_path, name])  # type: ignore[arg-type]
                    fields.append(Field(name, nested, is_array=True, is_complex=True))
                else:
                    raise UnsupportedSchema(
                        f"Unsupported type {json.dumps(it)} for array item {where}"
                    )
            else:
                raise UnsupportedSchema(f"Unsupported type {json.dumps(t)} for {where}")
        datatypes[type_name] = fields

    add_fields(root, root_type_name, [])
    return datatypes


def plottable(value: Any) -> bool:
    """``isChartValue`` of the Plot panel: numbers, booleans, strings (and times); ``null``
    and a missing field are not plotted."""
    return isinstance(value, bool | int | float | str)
