"""``audit --mcap-out AUDIT.mcap``: the audit's traces as an MCAP file Foxglove opens.

JSON messages with JSON Schemas, not protobuf: the traces are vectors of a size that
depends on the model (no well-known Foxglove schema is a plain vector), JSON is what
Foxglove's Plot panel reads field by field (``/audit/log/y.values[0]``) and what any
tool can read without a descriptor set, and the schemas are what the tests validate
every message against. The verdict is a ``foxglove.Log`` message (Foxglove's published
JSON Schema, which its Log panel recognises by name). Channels are listed in
:mod:`.channels`; each channel's metadata holds its component ``labels`` and ``units``
(JSON lists), as the recorder's do (docs/log-layout.md). Chunks are zstd-compressed
with CRCs; the file is written under a temporary name and renamed
(:mod:`confaudit._atomic`).
"""

from __future__ import annotations

import json
import math
import os
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from confaudit import _atomic
from confaudit._version import __version__
from confaudit.errors import OutputError
from confaudit.outputs.foxglove.channels import VERDICT_TOPIC, Trace, traces

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult

#: ``confaudit.Trace``: one grid point of one trace.
TRACE_SCHEMA: dict[str, Any] = {
    "title": "confaudit.Trace",
    "description": "One sample of an audit trace: the values at grid point k; a row "
    "with a missing or non-finite entry has no values and lists those entries in missing.",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
            "required": ["sec", "nsec"],
            "additionalProperties": False,
        },
        "k": {"type": "integer", "minimum": 0},
        # plain numbers: Foxglove's schema parser takes one type per array item, and its
        # Plot panel skips a message whose path yields nothing, so a row with a gap is
        # written without values (the .rrd's empty batch) instead of with nulls
        "values": {"type": "array", "items": {"type": "number"}},
        "missing": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
    "required": ["timestamp", "k", "values"],
    "additionalProperties": False,
}
#: Foxglove's ``foxglove.Log`` JSON Schema (levels 0 UNKNOWN .. 5 FATAL).
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": TRACE_SCHEMA["properties"]["timestamp"],
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": name, "const": i}
                for i, name in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))
            ],
        },
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
LOG_INFO, LOG_WARNING = 2, 3
METADATA_NAME = "confaudit_audit"
CHUNK_SIZE = 1 << 20


def write_audit_mcap(result: AuditResult, path: str | os.PathLike[str]) -> list[str]:
    """Write ``result``'s traces to ``path`` (atomically); return the topics written."""
    chans = traces(result)
    with _atomic.atomic_path(path) as tmp:
        try:
            with open(tmp, "wb") as fh:
                topics = _write(fh, result, chans)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return topics


def _write(fh: Any, result: AuditResult, chans: list[Trace]) -> list[str]:
    from confaudit.outputs.text import audit_summary

    log = result.log
    w = Writer(fh, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
    w.start(profile="", library=f"confaudit/{__version__}")
    trace_schema = w.register_schema(
        "confaudit.Trace", "jsonschema", json.dumps(TRACE_SCHEMA).encode()
    )
    log_schema = w.register_schema("foxglove.Log", "jsonschema", json.dumps(LOG_SCHEMA).encode())
    verdict = w.register_channel(VERDICT_TOPIC, "json", log_schema)
    ids = [
        w.register_channel(
            c.topic,
            "json",
            trace_schema,
            {"labels": json.dumps(list(c.labels)), "units": json.dumps(list(c.units))},
        )
        for c in chans
    ]
    t0 = log.t0_ns
    level = LOG_WARNING if result.leaks or result.consistency.passed is False else LOG_INFO
    message = {
        "timestamp": _stamp(t0),
        "level": level,
        "message": audit_summary(result),
        "name": "confaudit audit",
        "file": result.log_path,
        "line": 0,
    }
    w.add_message(verdict, t0, json.dumps(message).encode(), t0, 0)
    times = [t0 + round(k * log.sample_time * 1e9) for k in range(log.samples)]
    rows = [_rows(c.values) for c in chans]
    # time order across channels: every channel's message k, then k + 1
    for k, t in enumerate(times):
        head = f'{{"timestamp": {json.dumps(_stamp(t))}, "k": {k}, "values": '
        for cid, r in zip(ids, rows, strict=True):
            w.add_message(cid, t, (head + r[k] + "}").encode(), t, k)
    w.add_metadata(
        METADATA_NAME,
        {
            "log": result.log_path,
            "model": result.model.name or "",
            "verdict": str(result.theory.verdict),
            "sample_time": repr(float(log.sample_time)),
            "t0_ns": str(int(t0)),
            "samples": str(int(log.samples)),
            "tool_version": __version__,
        },
    )
    w.finish()  # type: ignore[no-untyped-call]
    return [VERDICT_TOPIC, *(c.topic for c in chans)]


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _rows(values: Any) -> list[str]:
    """Each row of ``values`` as the JSON text after ``"values": `` (a row with a
    non-finite entry: no values, and the indices of those entries in ``missing``)."""
    a = np.asarray(values, dtype=np.float64)
    if bool(np.isfinite(a).all()):
        return [json.dumps(r) for r in a.tolist()]
    return [
        json.dumps(r)
        if all(map(math.isfinite, r))
        else '[], "missing": ' + json.dumps([j for j, v in enumerate(r) if not math.isfinite(v)])
        for r in a.tolist()
    ]
