"""What :func:`confaudit.logs.read.read_log` returns: a log on its sample grid.

Frozen records only; arrays are read-only. :meth:`LogData.from_arrays` makes the same
record from arrays already on a grid (a notebook's data), without a file. ``DamageReport.to_json`` gives the damage
details that the audit JSON puts beside ``damaged``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from confaudit._validate import finite_rows
from confaudit.errors import ArrayError, LogError
from confaudit.limits import check_array_rows, check_log_times, check_sample_time
from confaudit.logs.fastpath import F64Array
from confaudit.logs.grid import BoolArray, missing_ranges
from confaudit.logs.importmeta import parse_y_offset_text
from confaudit.model._display import compact_repr

if TYPE_CHECKING:
    from confaudit.logs.stamps import StampCheck

Role = Literal["measurement", "controller_state", "actuator"]
#: Where the sample time came from: given explicitly, the recorder's metadata, the log's
#: ``model.toml`` attachment, the model the audit uses, or the median message spacing.
SampleTimeSource = Literal["argument", "metadata", "model.toml", "model", "message spacing"]
#: Which time places a message on the grid: its log time, its publish time (MCAP), or the
#: ``header.stamp`` inside it.
Clock = Literal["log", "publish", "header"]
#: How a channel's values came onto the grid: its own times make the grid, or the rule
#: that brought it there (:data:`.grid.AlignRule`).
Alignment = Literal["grid", "hold", "nearest"]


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
        For an empty topic or field, or anything but a string.
    """
    if not isinstance(text, str):
        raise LogError(f"expected TOPIC[:FIELD] as a string, got {type(text).__name__}")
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
    Messages of the topics read that were recovered but not used are counted by reason:
    ``duplicate_messages`` (of the grid topic: a grid point already had one), ``outside_messages`` (before
    ``t0`` or past the grid) and ``undecodable_messages``; ``off_grid_messages`` were used
    but lay more than a quarter sample from their grid point.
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
    duplicate_messages: int = 0
    outside_messages: int = 0
    undecodable_messages: int = 0
    off_grid_messages: int = 0

    @property
    def dropped_messages(self) -> int:
        """Recovered messages of the topics read that did not become a sample."""
        return self.duplicate_messages + self.outside_messages + self.undecodable_messages

    def dropped_json(self) -> dict[str, int]:
        """``damage.dropped_messages`` of docs/json.md: the count per reason and the total."""
        return {
            "duplicate": self.duplicate_messages,
            "outside_grid": self.outside_messages,
            "undecodable": self.undecodable_messages,
            "total": self.dropped_messages,
        }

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
            "dropped_messages": self.dropped_json(),
            "off_grid_messages": self.off_grid_messages,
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
    """A topic that was read: its role, resolved field, width and how it was decoded.

    ``field_inferred``: no field was named and the reader chose it (the only repeated
    float field, or the lone scalar one). ``labels`` and ``units`` name the components
    (from the channel metadata the recorder writes, else the field's name), one per
    column; a unit is ``""`` where none is known.

    How it came onto the grid (:func:`.grid.align`): ``alignment`` is ``grid`` for the
    topic whose own times make the grid (each message on its grid point), else the rule
    (``hold``, ``nearest``); ``unused`` messages no grid point takes (a later one on the
    same grid point, or a nearer one); ``missing_samples`` grid points of the window where
    it has no value. Its own rate (:class:`.grid.Timing`): ``period_s`` (``None``: fewer
    than two distinct times), the jitter of its intervals about it, its ``dropouts`` and
    the messages they lack.
    """

    role: Role
    topic: str
    field: str
    width: int
    messages: int
    fast: bool
    undecodable: int
    duplicates: int
    outside: int = 0
    off_grid: int = 0
    field_inferred: bool = False
    labels: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    alignment: Alignment = "grid"
    unused: int = 0
    missing_samples: int = 0
    period_s: float | None = None
    jitter_rms_s: float = 0.0
    jitter_max_s: float = 0.0
    dropouts: int = 0
    dropout_messages: int = 0

    @property
    def rate_hz(self) -> float | None:
        """Messages per second: ``1 / period_s``."""
        return None if self.period_s is None else 1.0 / self.period_s

    header_stamps: StampCheck | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "topic": self.topic,
            "field": self.field,
            "field_inferred": self.field_inferred,
            "width": self.width,
            "messages": self.messages,
            "labels": list(self.labels),
            "units": list(self.units),
            "alignment": self.alignment,
            "rate_hz": self.rate_hz,
            "period_s": self.period_s,
            "jitter_rms_s": self.jitter_rms_s,
            "jitter_max_s": self.jitter_max_s,
            "dropouts": self.dropouts,
            "dropout_messages": self.dropout_messages,
            "missing_samples": self.missing_samples,
            "unused_messages": self.unused,
            "header_stamps": None if self.header_stamps is None else self.header_stamps.to_json(),
        }


@dataclass(frozen=True)
class TimeJitter:
    """How far the chosen clock's times of the measurement messages are from their grid
    points ``t0 + k Ts``: root mean square and largest absolute deviation, in seconds."""

    clock: Clock
    rms_s: float
    max_s: float

    def to_json(self) -> dict[str, Any]:
        return {"clock": self.clock, "rms_s": self.rms_s, "max_s": self.max_s}


@dataclass(frozen=True, eq=False)
class LogInfo:
    """A log on its sample grid, without its arrays (what a streaming read describes).

    Attributes
    ----------
    t0_ns
        Log time of grid point 0 (after the ``start`` window is applied).
    n_y, n_xc, n_u
        Widths of the measurement, the controller state and the actuator (``None``:
        not in the log).
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    t0_ns: int
    sample_time: float
    sample_time_source: SampleTimeSource
    samples: int
    model_toml: str | None
    metadata: Mapping[str, Mapping[str, str]]
    channels: tuple[ChannelInfo, ...]
    sources: tuple[SourceInfo, ...]
    damage: DamageReport
    missing_samples: int
    used_fast_path: bool
    profile: str
    n_y: int
    n_xc: int | None
    n_u: int | None
    #: Why a ``model.toml`` attachment the log has could not be used (not UTF-8, CRC
    #: mismatch), or None.
    model_toml_problem: str | None = field(default=None, kw_only=True)
    #: The clock the grid was built on and the jitter of the messages against the grid.
    time_jitter: TimeJitter | None = field(default=None, kw_only=True)

    @property
    def has_xc(self) -> bool:
        return self.n_xc is not None

    @property
    def has_u(self) -> bool:
        return self.n_u is not None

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
        return parse_y_offset_text(text, self.n_y, LogError)


@dataclass(frozen=True, eq=False, repr=False)
class LogData(LogInfo):
    """A log on its sample grid (arrays are read-only).

    Attributes
    ----------
    y
        ``(samples, n_y)``; a row is all NaN where the sample is not usable.
    xc, u
        ``(samples, n)`` with NaN rows where absent, or None when not in the log.
    """

    y: F64Array
    xc: F64Array | None
    u: F64Array | None

    def __post_init__(self) -> None:
        widths = (
            self.y.shape[1],
            None if self.xc is None else self.xc.shape[1],
            None if self.u is None else self.u.shape[1],
        )
        if widths != (self.n_y, self.n_xc, self.n_u):
            raise ValueError(f"widths {widths} disagree with the arrays")

    @property
    def usable(self) -> BoolArray:
        """Grid points with a finite measurement from every measurement topic."""
        return finite_rows(self.y)

    @property
    def info(self) -> LogInfo:
        """The description without the arrays."""
        return LogInfo(**{f.name: getattr(self, f.name) for f in fields(LogInfo)})

    @classmethod
    def from_arrays(
        cls,
        y: npt.ArrayLike,
        xc: npt.ArrayLike | None = None,
        u: npt.ArrayLike | None = None,
        *,
        sample_time: float,
        t0_ns: int = 0,
        expected_dims: int | None = None,
        expected_xc_dims: int | None = None,
        expected_u_dims: int | None = None,
    ) -> LogData:
        """A log of arrays already on the sample grid: row ``k`` is sample ``k``.

        What :func:`~confaudit.logs.read.read_log` gives for an intact MCAP log of the same
        arrays (:func:`confaudit.logs.write.write_arrays`), bit for bit in ``y``, ``xc``
        and ``u``: a row of ``y`` with any NaN or infinity is a missing sample (the whole
        row becomes NaN, counted in ``missing_samples``, ``missing_ranges`` and
        ``nonfinite_samples``); ``xc`` and ``u`` are kept as given, NaN where absent. There
        is no file: no channels, metadata or attachment, no damage (``chunks_total`` is
        ``None``), and the sources name the topic ``arrays``.

        Parameters
        ----------
        y, xc, u
            ``(samples, n)`` arrays of real numbers (a 1-D array is one channel); ``xc``
            and ``u`` may be left out.
        sample_time
            Seconds between rows.
        t0_ns
            Time of row 0, in nanoseconds.
        expected_dims, expected_xc_dims, expected_u_dims
            Widths the model needs; a different width raises.

        Raises
        ------
        ArrayError
            Not real numbers, not 1-D or 2-D, empty, of different lengths or widths other
            than expected, a sample time or ``t0_ns`` out of range, or no usable row of
            ``y``.
        """
        sample_time = check_sample_time(sample_time, "sample_time", ArrayError)
        try:  # the length, before any copy of a (broadcast) view
            rows = int(np.shape(y)[0]) if np.ndim(y) else 0
        except (ValueError, TypeError):
            rows = 0  # ragged or not numbers: _signal says which
        check_array_rows(rows, ArrayError)
        check_log_times(t0_ns, max(rows, 1), sample_time, ArrayError)
        Y = _signal(y, "y", expected_dims)
        samples = int(Y.shape[0])
        others: dict[str, F64Array | None] = {}
        for key, value, width in (("xc", xc, expected_xc_dims), ("u", u, expected_u_dims)):
            arr = None if value is None else _signal(value, key, width)
            if arr is not None and arr.shape[0] != samples:
                raise ArrayError(f"{key} has {arr.shape[0]} rows but y has {samples}")
            others[key] = arr
        usable: BoolArray = finite_rows(Y)
        if not usable.any():
            raise ArrayError("no usable measurement: every row of y holds NaN or infinity")
        Y[~usable] = np.nan
        bad = int((~usable).sum())
        roles: tuple[tuple[Role, str, F64Array | None], ...] = (
            ("measurement", "y", Y),
            ("controller_state", "xc", others["xc"]),
            ("actuator", "u", others["u"]),
        )
        sources = tuple(
            SourceInfo(
                role,
                "arrays",
                key,
                int(a.shape[1]),
                samples,
                False,
                0,
                0,
                missing_samples=int((~finite_rows(a)).sum()),
                period_s=float(sample_time) if samples > 1 else None,
            )
            for role, key, a in roles
            if a is not None
        )
        for a in (Y, *others.values()):
            if a is not None:
                a.setflags(write=False)
        return cls(
            t0_ns=int(t0_ns),
            sample_time=float(sample_time),
            sample_time_source="argument",
            samples=samples,
            y=Y,
            xc=others["xc"],
            u=others["u"],
            model_toml=None,
            metadata=MappingProxyType({}),
            channels=(),
            sources=sources,
            damage=DamageReport(
                damaged=False,
                chunks_total=None,
                chunks_lost=0,
                crc_failures=0,
                truncated=False,
                summary_intact=True,
                missing_ranges=tuple(missing_ranges(usable)),
                nonfinite_samples=bad,
                notes=(),
            ),
            missing_samples=bad,
            used_fast_path=False,
            profile="",
            n_y=int(Y.shape[1]),
            n_xc=None if others["xc"] is None else int(others["xc"].shape[1]),
            n_u=None if others["u"] is None else int(others["u"].shape[1]),
            time_jitter=TimeJitter("log", 0.0, 0.0),  # rows are on the grid by definition
        )


def _signal(value: npt.ArrayLike, key: str, width: int | None) -> F64Array:
    """A writable float64 ``(samples, n)`` copy of ``value`` (1-D: one channel)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise ArrayError(f"{key}: not an array of numbers") from None
    if raw.dtype.kind not in "iuf":
        raise ArrayError(f"{key}: entries must be real numbers, got dtype {raw.dtype}")
    arr = np.array(raw, dtype=np.float64, copy=True)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise ArrayError(f"{key}: expected a (samples, n) array, got {arr.ndim} dimensions")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ArrayError(f"{key}: empty ({arr.shape[0]}x{arr.shape[1]})")
    if width is not None and arr.shape[1] != width:
        raise ArrayError(
            f"{key} has {arr.shape[1]} columns but the model expects {width} "
            "(rows are samples, columns channels)"
        )
    return arr
