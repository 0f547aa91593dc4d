"""What :func:`confaudit.logs.read.read_log` returns: a log on its sample grid.

Frozen records only; arrays are read-only. ``DamageReport.to_json`` gives the damage
details that the audit JSON puts beside ``damaged``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from confaudit.errors import LogError
from confaudit.logs.fastpath import F64Array
from confaudit.logs.grid import BoolArray
from confaudit.logs.importmeta import parse_y_offset_text

Role = Literal["measurement", "controller_state", "actuator"]
#: Where the sample time came from: given explicitly, the recorder's metadata, the log's
#: ``model.toml`` attachment, the model the audit uses, or the median message spacing.
SampleTimeSource = Literal["argument", "metadata", "model.toml", "model", "message spacing"]


@dataclass(frozen=True)
class TopicField:
    """A topic and an optional dotted field path into its decoded messages."""

    topic: str
    field: str | None = None

    def __str__(self) -> str:
        return self.topic if self.field is None else f"{self.topic}:{self.field}"


def parse_topic_field(text: str) -> TopicField:
    """Parse ``TOPIC[:FIELD]`` (the field is after the last colon).

    Raises
    ------
    LogError
        For an empty topic or field.
    """
    topic, sep, field = text.rpartition(":")
    if not sep:
        topic, field = text, ""
    if not topic or (sep and not field):
        raise LogError(f"{text!r} is not TOPIC[:FIELD]")
    return TopicField(topic, field or None)


@dataclass(frozen=True)
class DamageReport:
    """What was wrong with the file and what it cost.

    ``missing_ranges`` are half-open runs ``[k0, k1)`` of grid points without a usable
    measurement (gaps, lost chunks, NaN/inf). With an intact summary ``chunks_total`` and
    ``chunks_lost`` are exact; without it ``chunks_total`` is None unless the whole data
    section could be walked, and ``chunks_lost`` counts the lost chunks that could still
    be recognised as chunks (a lower bound; the notes name unreadable byte ranges). A lost
    head or tail of the log is in ``missing_ranges`` only when the summary says it existed.
    """

    damaged: bool
    chunks_total: int | None
    chunks_lost: int
    crc_failures: int
    truncated: bool
    summary_intact: bool
    missing_ranges: tuple[tuple[int, int], ...]
    nonfinite_samples: int
    notes: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types, for the audit report beside ``damaged``."""
        return {
            "damaged": self.damaged,
            "chunks_total": self.chunks_total,
            "chunks_lost": self.chunks_lost,
            "crc_failures": self.crc_failures,
            "truncated": self.truncated,
            "summary_intact": self.summary_intact,
            "missing_ranges": [list(r) for r in self.missing_ranges],
            "nonfinite_samples": self.nonfinite_samples,
            "notes": list(self.notes),
        }


@dataclass(frozen=True)
class ChannelInfo:
    """A channel found in the log and how many of its messages were recovered."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    messages: int


@dataclass(frozen=True)
class SourceInfo:
    """A topic that was read: its role, resolved field, width and how it was decoded."""

    role: Role
    topic: str
    field: str
    width: int
    messages: int
    fast: bool
    undecodable: int
    duplicates: int


@dataclass(frozen=True, eq=False)
class LogData:
    """A log on its sample grid (arrays are read-only).

    Attributes
    ----------
    t0_ns
        Log time of grid point 0 (after the ``start`` window is applied).
    y
        ``(samples, n_y)``; a row is all NaN where the sample is not usable.
    xc, u
        ``(samples, n)`` with NaN rows where absent, or None when not in the log.
    """

    t0_ns: int
    sample_time: float
    sample_time_source: SampleTimeSource
    samples: int
    y: F64Array
    xc: F64Array | None
    u: F64Array | None
    model_toml: str | None
    metadata: Mapping[str, Mapping[str, str]]
    channels: tuple[ChannelInfo, ...]
    sources: tuple[SourceInfo, ...]
    damage: DamageReport
    missing_samples: int
    used_fast_path: bool
    profile: str

    @property
    def usable(self) -> BoolArray:
        """Grid points with a finite measurement from every measurement topic."""
        return np.asarray(np.isfinite(self.y).all(axis=1))

    @property
    def y_offset(self) -> F64Array | None:
        """The operating point stored in the ``confaudit`` metadata (``y_offset``), or None.

        An importer writes it (docs/log-layout.md) as a JSON list of ``n_y`` floats.

        Raises
        ------
        LogError
            When the metadata value is not such a list.
        """
        text = self.metadata.get("confaudit", {}).get("y_offset")
        if text is None:
            return None
        return parse_y_offset_text(text, int(self.y.shape[1]), LogError)
