"""Read an MCAP log (ours or foreign, intact or damaged) onto the sample grid.

One call, :func:`read_log`, gives the auditor everything: the measurement ``y`` on the
grid ``k = round((t - t0)/Ts)`` (``t0`` the first log time of the first measurement topic,
several measurement topics concatenated column-wise in the order given), the controller
state and actuator channels on the same grid when present, the ``model.toml`` attachment,
the metadata records, and a :class:`DamageReport`. A grid point is usable only if every
measurement topic has a finite value there; elsewhere the whole row of ``y`` is NaN, so
the filters treat it as a prediction-only step (Issue 4, item 2). Damage is reported,
never raised; only an unusable log raises :class:`~confaudit.errors.LogError`.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from confaudit.errors import LogError
from confaudit.logs import grid
from confaudit.logs.decode import Series, decode_topic, topic_channels
from confaudit.logs.fastpath import F64Array
from confaudit.logs.salvage import Scan, scan_file

DEFAULT_MEASUREMENT = "/plant/y"
DEFAULT_CONTROLLER_STATE = "/controller/xc"
DEFAULT_ACTUATOR = "/plant/u"
MODEL_ATTACHMENT = "model.toml"
METADATA_NAME = "confaudit"
#: Relative disagreement beyond which a stated sample time loses to the message spacing.
SAMPLE_TIME_RTOL = 1e-3

Role = Literal["measurement", "controller_state", "actuator"]
SampleTimeSource = Literal["argument", "metadata", "model.toml", "message spacing"]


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
    def usable(self) -> grid.BoolArray:
        """Grid points with a finite measurement from every measurement topic."""
        return np.asarray(np.isfinite(self.y).all(axis=1))


def read_log(
    path: str | os.PathLike[str],
    *,
    measurement: Sequence[TopicField] | None = None,
    controller_state: TopicField | None = None,
    actuator: TopicField | None = None,
    sample_time: float | None = None,
    start: float | None = None,
    end: float | None = None,
    expected_dims: int | None = None,
    expected_xc_dims: int | None = None,
    expected_u_dims: int | None = None,
    allow_fast: bool = True,
) -> LogData:
    """Read the MCAP log at ``path`` onto its sample grid.

    Parameters
    ----------
    measurement
        Sensor topics, concatenated in order (default ``/plant/y``).
    controller_state, actuator
        Default ``/controller/xc`` and ``/plant/u`` when the log has them.
    sample_time
        Seconds; else the ``confaudit`` metadata's, else the ``model.toml`` attachment's
        (each only if it agrees with the message spacing), else the median spacing.
    start, end
        Window in seconds from ``t0`` (inclusive).
    expected_dims, expected_xc_dims, expected_u_dims
        Widths the model needs; a different width raises.
    allow_fast
        False forces the library decoders (the fast path gives identical arrays).

    Raises
    ------
    LogError
        Unreadable, empty or non-MCAP file, unknown topic, no usable measurement, a
        field that is missing/ambiguous/not numeric, or a width that disagrees.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise LogError(f"cannot read log {os.fspath(path)}: {exc.strerror or exc}") from None
    return read_log_bytes(
        data,
        measurement=measurement,
        controller_state=controller_state,
        actuator=actuator,
        sample_time=sample_time,
        start=start,
        end=end,
        expected_dims=expected_dims,
        expected_xc_dims=expected_xc_dims,
        expected_u_dims=expected_u_dims,
        allow_fast=allow_fast,
    )


def read_log_bytes(
    data: bytes,
    *,
    measurement: Sequence[TopicField] | None = None,
    controller_state: TopicField | None = None,
    actuator: TopicField | None = None,
    sample_time: float | None = None,
    start: float | None = None,
    end: float | None = None,
    expected_dims: int | None = None,
    expected_xc_dims: int | None = None,
    expected_u_dims: int | None = None,
    allow_fast: bool = True,
) -> LogData:
    """:func:`read_log` on the bytes of a file."""
    scan = scan_file(bytes(data))
    return _Assembler(scan, allow_fast).run(
        list(measurement) if measurement else [TopicField(DEFAULT_MEASUREMENT)],
        controller_state,
        actuator,
        sample_time,
        start,
        end,
        {
            "measurement": expected_dims,
            "controller_state": expected_xc_dims,
            "actuator": expected_u_dims,
        },
    )


class _Assembler:
    def __init__(self, scan: Scan, allow_fast: bool) -> None:
        self.scan = scan
        self.allow_fast = allow_fast
        self.notes: list[str] = list(scan.notes)
        self.topics = sorted({c.topic for c in scan.channels.values()})

    def _missing_topic(self, role: str, topic: str) -> LogError:
        if not self.topics:
            why = (
                "their definitions were in lost chunks and the summary is lost"
                if self.scan.damaged
                else "the log defines no channels"
            )
            return LogError(f"no usable {role} channel: no channel recovered ({why})")
        return LogError(
            f"{role} topic {topic} is not in the log (topics: {', '.join(self.topics)})"
        )

    def _optional(self, given: TopicField | None, default: str) -> TopicField | None:
        if given is not None:
            return given
        return TopicField(default) if default in self.topics else None

    def _decode(self, tf: TopicField, role: Role, expected: int | None) -> Series:
        if tf.topic not in self.topics:
            raise self._missing_topic(role.replace("_", " "), tf.topic)
        series = decode_topic(self.scan, tf.topic, tf.field, allow_fast=self.allow_fast)
        if series.undecodable:
            self.notes.append(
                f"{series.undecodable} messages on {tf.topic} could not be decoded at "
                f"{series.field}: treated as missing"
            )
        width = series.values.shape[1]
        if (
            role != "measurement"
            and expected is not None
            and series.values.shape[0]
            and width != expected
        ):
            raise LogError(
                f"{role.replace('_', ' ')} {tf.topic}:{series.field} has {width} values per "
                f"message but the model expects {expected}"
            )
        return series

    def run(
        self,
        measurement: list[TopicField],
        controller_state: TopicField | None,
        actuator: TopicField | None,
        sample_time: float | None,
        start: float | None,
        end: float | None,
        expected: dict[str, int | None],
    ) -> LogData:
        meas = [self._decode(tf, "measurement", None) for tf in measurement]
        for s in meas:
            if s.values.shape[0] == 0:
                raise LogError(f"no usable measurement: no message on {s.topic} was recovered")
            if s.values.shape[1] == 0:
                raise LogError(f"no usable measurement: {s.topic}:{s.field} holds empty vectors")
        n_y = sum(s.values.shape[1] for s in meas)
        if expected["measurement"] is not None and n_y != expected["measurement"]:
            parts = " + ".join(f"{s.topic}:{s.field} ({s.values.shape[1]})" for s in meas)
            raise LogError(
                f"measurement has {n_y} values per sample ({parts}) but the model expects "
                f"n_y = {expected['measurement']}"
            )
        xc_tf = self._optional(controller_state, DEFAULT_CONTROLLER_STATE)
        u_tf = self._optional(actuator, DEFAULT_ACTUATOR)
        xc = (
            self._decode(xc_tf, "controller_state", expected["controller_state"]) if xc_tf else None
        )
        u = self._decode(u_tf, "actuator", expected["actuator"]) if u_tf else None

        model_toml = self._model_toml()
        metadata = self._metadata()
        ts, ts_source = self._sample_time(sample_time, meas[0], metadata, model_toml)
        ts_ns = ts * 1e9
        t0 = self._t0(meas[0], ts_ns, metadata)
        samples = self._samples(meas, t0, ts_ns)

        y = np.full((samples, n_y), np.nan)
        present_bad = np.zeros(samples, bool)
        sources: list[SourceInfo] = []
        col = 0
        for s in meas:
            p = grid.place(s.times, t0, ts_ns, samples)
            w = s.values.shape[1]
            block = s.values[p.rows]
            y[p.k, col : col + w] = block
            present_bad[p.k[~np.isfinite(block).all(axis=1)]] = True
            col += w
            self._placement_notes(s, p)
            sources.append(self._source("measurement", s, p))
        usable: grid.BoolArray = np.asarray(np.isfinite(y).all(axis=1))

        extra: dict[str, F64Array | None] = {"xc": None, "u": None}
        roles: tuple[tuple[str, Series | None, Role], ...] = (
            ("xc", xc, "controller_state"),
            ("u", u, "actuator"),
        )
        for key, series, role in roles:
            if series is None:
                continue
            if series.values.shape[0] == 0:
                self.notes.append(f"no message on {series.topic} was recovered: {key} left out")
                continue
            p = grid.place(series.times, t0, ts_ns, samples)
            extra[key] = grid.fill(samples, series.values, p)
            self._placement_notes(series, p)
            sources.append(self._source(role, series, p))

        lo, hi = self._window(start, end, ts, samples)
        y = y[lo:hi]
        usable = usable[lo:hi]
        y[~usable] = np.nan
        if not usable.any():
            raise LogError(
                "no usable measurement: every sample in the window is missing or not finite"
            )
        ranges = grid.missing_ranges(usable)
        damage = DamageReport(
            damaged=self.scan.damaged,
            chunks_total=self.scan.chunks_total,
            chunks_lost=self.scan.chunks_lost,
            crc_failures=self.scan.crc_failures,
            truncated=self.scan.truncated,
            summary_intact=self.scan.summary_intact,
            missing_ranges=tuple(ranges),
            nonfinite_samples=int(present_bad[lo:hi].sum()),
            notes=tuple(self.notes),
        )
        return LogData(
            t0_ns=t0 + round(lo * ts_ns),
            sample_time=ts,
            sample_time_source=ts_source,
            samples=hi - lo,
            y=_frozen(y),
            xc=_frozen(extra["xc"][lo:hi]) if extra["xc"] is not None else None,
            u=_frozen(extra["u"][lo:hi]) if extra["u"] is not None else None,
            model_toml=model_toml,
            metadata=metadata,
            channels=self._channels(),
            sources=tuple(sources),
            damage=damage,
            missing_samples=int((~usable).sum()),
            used_fast_path=all(s.fast for s in (*meas, xc, u) if s is not None),
            profile=self.scan.profile,
        )

    # -- pieces ------------------------------------------------------------------------------

    def _source(self, role: Role, s: Series, p: grid.Placement) -> SourceInfo:
        return SourceInfo(
            role=role,
            topic=s.topic,
            field=s.field,
            width=int(s.values.shape[1]),
            messages=int(s.values.shape[0]),
            fast=s.fast,
            undecodable=s.undecodable,
            duplicates=p.duplicates,
        )

    def _placement_notes(self, s: Series, p: grid.Placement) -> None:
        if p.duplicates:
            self.notes.append(
                f"{p.duplicates} messages on {s.topic} share a grid point with an earlier "
                "one: the first kept"
            )
        if p.outside:
            self.notes.append(f"{p.outside} messages on {s.topic} fall outside the sample grid")
        if p.off_grid:
            self.notes.append(
                f"{p.off_grid} messages on {s.topic} are more than Ts/4 off their grid point"
            )

    def _model_toml(self) -> str | None:
        for att in self.scan.attachments:
            if att.name == MODEL_ATTACHMENT:
                try:
                    return att.data.decode("utf-8")
                except UnicodeDecodeError:
                    self.notes.append("model.toml attachment is not UTF-8: ignored")
                    return None
        return None

    def _metadata(self) -> dict[str, Mapping[str, str]]:
        out: dict[str, Mapping[str, str]] = {}
        for name, record in self.scan.metadata:
            if name in out:
                self.notes.append(f"metadata record {name!r} appears twice: first kept")
                continue
            out[name] = dict(record)
        return out

    def _sample_time(
        self,
        given: float | None,
        first: Series,
        metadata: Mapping[str, Mapping[str, str]],
        model_toml: str | None,
    ) -> tuple[float, SampleTimeSource]:
        if given is not None:
            if not (math.isfinite(given) and given > 0):
                raise LogError(f"sample time must be a positive number of seconds, not {given}")
            return float(given), "argument"
        steps = np.diff(np.sort(first.times))
        steps = steps[steps > 0]
        spacing = float(np.median(steps)) / 1e9 if steps.size else None
        stated: list[tuple[SampleTimeSource, Any]] = [
            ("metadata", metadata.get(METADATA_NAME, {}).get("sample_time")),
            ("model.toml", _toml_sample_time(model_toml)),
        ]
        for source, raw in stated:
            if raw is None:
                continue
            try:
                value = float(raw)
            except (TypeError, ValueError):
                self.notes.append(f"sample_time in {source} is not a number: ignored")
                continue
            if not (math.isfinite(value) and value > 0):
                self.notes.append(f"sample_time in {source} is not positive: ignored")
            elif spacing is not None and abs(value - spacing) > SAMPLE_TIME_RTOL * value:
                self.notes.append(
                    f"sample_time {value} in {source} disagrees with the message spacing "
                    f"{spacing}: ignored"
                )
            else:
                return value, source
        if spacing is None or spacing <= 0:
            raise LogError(
                f"cannot tell the sample time from {first.topic} (fewer than two distinct "
                "log times): give it"
            )
        return spacing, "message spacing"

    def _t0(self, first: Series, ts_ns: float, metadata: Mapping[str, Mapping[str, str]]) -> int:
        t_first = int(first.times.min())
        ids = {c.id for c in topic_channels(self.scan, first.topic)}
        earlier = [
            span.start_time
            for span in self.scan.lost_spans
            if span.start_time < t_first and (not span.channels or span.channels & ids)
        ]
        t0 = t_first
        if earlier:
            # A lost chunk held earlier samples: extend the grid back by whole samples.
            back = round((t_first - min(earlier)) / ts_ns)
            t0 = t_first - round(back * ts_ns)
            if back:
                self.notes.append(f"{back} samples before the first recovered one were lost")
        stated = metadata.get(METADATA_NAME, {}).get("t0_ns")
        if (
            stated is not None
            and stated.lstrip("-").isdigit()
            and abs(int(stated) - t0) < ts_ns / 4
        ):
            t0 = int(stated)  # the recorder's exact t0 removes the nanosecond rounding
        return t0

    def _samples(self, meas: list[Series], t0: int, ts_ns: float) -> int:
        last = max(int(grid.grid_index(s.times, t0, ts_ns).max()) for s in meas)
        ids = {c.id for c in topic_channels(self.scan, meas[0].topic)}
        for span in self.scan.lost_spans:
            if not span.channels or span.channels & ids:
                last = max(last, int(grid.grid_index(np.array([span.end_time]), t0, ts_ns)[0]))
        samples = last + 1
        messages = sum(s.values.shape[0] for s in meas)
        if samples < 1 or samples > 10 * messages + 1_000_000:
            raise LogError(
                f"sample grid of {samples} points for {messages} measurement messages: "
                "log times or the sample time are implausible"
            )
        return samples

    def _window(
        self, start: float | None, end: float | None, ts: float, samples: int
    ) -> tuple[int, int]:
        for name, v in (("start", start), ("end", end)):
            if v is not None and not math.isfinite(v):
                raise LogError(f"--{name} must be a finite number of seconds, not {v}")
        lo = 0 if start is None else max(0, math.ceil(start / ts - 1e-9))
        hi = samples if end is None else min(samples, math.floor(end / ts + 1e-9) + 1)
        if hi <= lo:
            raise LogError(
                f"time window [{start}, {end}] s holds no samples (the log spans 0 to "
                f"{(samples - 1) * ts:g} s)"
            )
        return lo, hi

    def _channels(self) -> tuple[ChannelInfo, ...]:
        counts = np.zeros(1 << 16, np.int64)
        for block in self.scan.blocks:
            counts += np.bincount(block.table.channel, minlength=1 << 16)
        out = []
        for c in sorted(self.scan.channels.values(), key=lambda c: c.id):
            schema = self.scan.schemas.get(c.schema_id)
            out.append(
                ChannelInfo(
                    id=c.id,
                    topic=c.topic,
                    message_encoding=c.message_encoding,
                    schema_name=schema.name if schema else "",
                    schema_encoding=schema.encoding if schema else "",
                    messages=int(counts[c.id]),
                )
            )
        return tuple(out)


def _toml_sample_time(text: str | None) -> Any:
    if text is None:
        return None
    try:
        return tomllib.loads(text).get("sample_time")
    except (tomllib.TOMLDecodeError, RecursionError):
        return None


def _frozen(a: F64Array) -> F64Array:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a
