"""A log source (:class:`~confaudit.logs.sources.base.LogSource`, any format) assembled
onto its sample grid.

The steps of :func:`confaudit.logs.read.read_log` after the source is opened: take the
times and values of the chosen topics from it, choose the sample time and ``t0``, place
every message on the grid ``k = round((t - t0)/Ts)`` (:mod:`.grid`), cut the time window
and report the damage.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import replace
from types import MappingProxyType
from typing import Any, TypedDict

import numpy as np

from confaudit import _exactsum as es
from confaudit._validate import finite_rows
from confaudit.errors import LogError
from confaudit.limits import MAX_SAMPLE_TIME, MIN_SAMPLE_TIME, check_sample_time
from confaudit.logs import grid, stamps
from confaudit.logs.decode import Series
from confaudit.logs.fastpath import F64Array, I64Array
from confaudit.logs.logdata import (
    Alignment,
    ChannelInfo,
    Clock,
    DamageReport,
    LogData,
    Role,
    SampleTimeSource,
    SourceInfo,
    TimeJitter,
    TopicField,
)
from confaudit.logs.salvage import LostSpan
from confaudit.logs.sources.base import LogSource
from confaudit.logs.suggest import did_you_mean

DEFAULT_MEASUREMENT = "/plant/y"
DEFAULT_CONTROLLER_STATE = "/controller/xc"
DEFAULT_ACTUATOR = "/plant/u"
MODEL_ATTACHMENT = "model.toml"
METADATA_NAME = "confaudit"
#: Relative disagreement beyond which a stated sample time loses to the message spacing.
SAMPLE_TIME_RTOL = 1e-3


class ReadOptions(TypedDict, total=False):
    """What to read (every key optional).

    measurement
        Sensor topics, concatenated in order (default ``/plant/y``).
    controller_state, actuator
        Default ``/controller/xc`` and ``/plant/u`` when the log has them.
    sample_time
        Seconds, as the user gives it (an override); else the ``confaudit`` metadata's,
        else the ``model.toml`` attachment's, else ``model_sample_time`` (each only if it
        agrees with the message spacing), else the median spacing.
    model_sample_time
        The sample time of the model the caller will audit with: a candidate, not an
        override, so that the caller can tell when the log says otherwise.
    start, end
        Window in seconds from ``t0`` (inclusive).
    expected_dims, expected_xc_dims, expected_u_dims
        Widths the model needs; a different width raises.
    allow_fast
        False forces the library decoders (the fast path gives identical arrays).
    clock
        ``log`` (default), ``publish`` or ``header``: which time of each message places
        it on the grid (``header``: its ``header.stamp``).
    grid
        The topic whose own message times make the grid (default: the first measurement
        topic); it need not be one of the channels read.
    align
        ``hold`` (default) or ``nearest``: how every channel but the grid topic is
        brought onto the grid (:func:`.grid.align`). The grid topic's messages are each
        on their own grid point, also with a ``sample_time`` other than its spacing.
    """

    measurement: Sequence[TopicField] | None
    controller_state: TopicField | None
    actuator: TopicField | None
    sample_time: float | None
    model_sample_time: float | None
    start: float | None
    end: float | None
    expected_dims: int | None
    expected_xc_dims: int | None
    expected_u_dims: int | None
    allow_fast: bool
    clock: Clock
    grid: TopicField | None
    align: grid.AlignRule


def one_line(text: str) -> str:
    """``text`` with its unprintable characters escaped (names come from the file)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class Assembler:
    """One log source assembled onto its sample grid (see :func:`confaudit.logs.read.read_log`)."""

    def __init__(self, source: LogSource, allow_fast: bool, clock: Clock = "log") -> None:
        self.source = source
        self.met = source.damage()
        self.allow_fast = allow_fast
        self.clock = clock
        self.notes: list[str] = list(self.met.notes)
        self.topics = list(source.topics())
        self.model_toml_problem: str | None = None
        self.line = grid.Timeline(0, 0, 0, 0)  # the first measurement topic's, once known
        self.stamp_checks: dict[str, stamps.StampCheck] = {}

    def _missing_topic(self, role: str, topic: str) -> LogError:
        if not self.topics:
            why = (
                "their definitions were in lost chunks and the summary is lost"
                if self.met.damaged
                else "the log defines no channels"
            )
            return LogError(f"no usable {role} channel: no channel recovered ({why})")
        hint = did_you_mean(topic, self.topics)
        return LogError(
            f"{role} topic {topic} is not in the log{hint} (topics: {', '.join(self.topics)})"
        )

    def _optional(self, given: TopicField | None, default: str) -> TopicField | None:
        if given is not None:
            return given
        return TopicField(default) if default in self.topics else None

    def _known(self, topic: str) -> bool:
        """Whether the source has ``topic``: listed, or a name the source resolves to
        channels (a ULog single-instance topic ``NAME`` is also ``NAME.0``)."""
        return topic in self.topics or bool(self.source.topic_ids(topic))

    def _decode(self, tf: TopicField, role: Role, expected: int | None) -> Series:
        if not self._known(tf.topic):
            raise self._missing_topic(role.replace("_", " "), tf.topic)
        series = self.source.series(
            tf.topic, tf.field, allow_fast=self.allow_fast, clock=self.clock
        )
        if self.clock == "header":
            series = self._header_stamps(series)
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

    def _header_stamps(self, series: Series) -> Series:
        """``series`` placed by its header stamps: refused when they cannot place it
        (:meth:`.stamps.StampCheck.problem`), its zero stamps (never set) left out."""
        check = stamps.check_stamps(series.topic, series.times)
        self.stamp_checks[series.topic] = check
        problem = check.problem()
        if problem is not None:
            other = " or its publish time" if self.source.format == "mcap" else ""
            raise LogError(
                f"topic {series.topic}: {problem}, so they cannot place it on the sample "
                f"grid: place it on its log time (when each message was recorded){other}",
                parameter="clock",
            )
        if check.zero:
            self.notes.append(
                f"{check.zero} messages on {series.topic} have a zero header stamp (never "
                "set): treated as missing"
            )
            keep = series.times != 0
            series = replace(series, times=series.times[keep], values=series.values[keep])
        if check.repeated:
            self.notes.append(
                f"{check.repeated} messages on {series.topic} repeat the header stamp of "
                "the message before"
            )
        return series

    def _with_stamps(self, info: SourceInfo) -> SourceInfo:
        """``info`` with its topic's :class:`.stamps.StampCheck` (placed by header stamps)."""
        check = self.stamp_checks.get(info.topic)
        return info if check is None else replace(info, header_stamps=check)

    def run(self, options: ReadOptions) -> LogData:
        """Decode the chosen topics, put them on the grid, cut the window, report damage."""
        expected = (
            options.get("expected_dims"),
            options.get("expected_xc_dims"),
            options.get("expected_u_dims"),
        )
        meas = self._measurements(
            list(options.get("measurement") or [TopicField(DEFAULT_MEASUREMENT)]), expected[0]
        )
        xc_tf = self._optional(options.get("controller_state"), DEFAULT_CONTROLLER_STATE)
        u_tf = self._optional(options.get("actuator"), DEFAULT_ACTUATOR)
        xc = self._decode(xc_tf, "controller_state", expected[1]) if xc_tf else None
        u = self._decode(u_tf, "actuator", expected[2]) if u_tf else None

        rule = check_align(options.get("align", "hold"))
        ref = self._grid_series(options.get("grid"), [*meas, xc, u])
        model_toml = self._model_toml()
        metadata = self._metadata()
        ts, ts_source = self._sample_time(
            options.get("sample_time"),
            ref,
            metadata,
            model_toml,
            options.get("model_sample_time"),
        )
        ts_ns = ts * 1e9
        t0 = self._t0(ref, ts_ns, metadata)
        samples = self._samples(ref, meas, t0, ts_ns)
        lo, hi = self._window(options.get("start"), options.get("end"), ts, samples)
        fit = Fitter(t0, ts_ns, samples, lo, hi, rule, ref)
        sources: list[SourceInfo] = []
        y, present_bad, jitter = self._place_measurements(meas, fit, sources)
        extra = {
            "xc": self._place_extra(xc, "controller_state", fit, sources),
            "u": self._place_extra(u, "actuator", fit, sources),
        }
        y = y[lo:hi]
        usable: grid.BoolArray = finite_rows(y)
        y[~usable] = np.nan
        if not usable.any():
            raise LogError(
                "no usable measurement: every sample in the window is missing or not finite"
            )
        y_out = _frozen(y)
        xc_out = None if extra["xc"] is None else _frozen(extra["xc"][lo:hi])
        u_out = None if extra["u"] is None else _frozen(extra["u"][lo:hi])
        return LogData(
            t0_ns=t0 + round(lo * ts_ns),
            sample_time=ts,
            sample_time_source=ts_source,
            samples=hi - lo,
            y=y_out,
            xc=xc_out,
            u=u_out,
            n_y=int(y_out.shape[1]),
            n_xc=None if xc_out is None else int(xc_out.shape[1]),
            n_u=None if u_out is None else int(u_out.shape[1]),
            model_toml=model_toml,
            metadata=metadata,
            channels=self._channels(),
            sources=tuple(self._with_stamps(info) for info in sources),
            damage=self._damage(usable, int(present_bad[lo:hi].sum()), sources),
            missing_samples=int((~usable).sum()),
            used_fast_path=all(s.fast for s in (*meas, xc, u) if s is not None),
            profile=self.source.profile,
            model_toml_problem=self.model_toml_problem,
            time_jitter=jitter,
        )

    # -- steps -----------------------------------------------------------------------------

    def _measurements(self, topics: list[TopicField], n_y: int | None) -> list[Series]:
        """The measurement topics, each usable, their widths adding up to the model's."""
        meas = [self._decode(tf, "measurement", None) for tf in topics]
        for s in meas:
            if s.values.shape[0] == 0:
                raise LogError(f"no usable measurement: no message on {s.topic} was recovered")
            if s.values.shape[1] == 0:
                raise LogError(f"no usable measurement: {s.topic}:{s.field} holds empty vectors")
        width = sum(s.values.shape[1] for s in meas)
        if n_y is not None and width != n_y:
            parts = " + ".join(f"{s.topic}:{s.field} ({s.values.shape[1]})" for s in meas)
            raise LogError(
                f"measurement has {width} values per sample ({parts}) but the model expects "
                f"n_y = {n_y}"
            )
        return meas

    def _grid_series(self, given: TopicField | None, read: list[Series | None]) -> Series:
        """The series whose times make the grid: the first measurement topic, or ``given``
        (one of the channels read when it names one, else its topic read for its times)."""
        first = read[0]
        assert first is not None
        if given is None:
            return first
        for s in read:
            if s is not None and s.topic == given.topic and given.field in (None, s.field):
                return s
        if given.topic not in self.topics:
            raise LogError(
                f"grid topic {given.topic} is not in the log (topics: {', '.join(self.topics)})",
                parameter="grid",
            )
        s = self.source.series(
            given.topic, given.field, allow_fast=self.allow_fast, clock=self.clock
        )
        if s.times.size == 0:
            raise LogError(f"no message on the grid topic {given.topic} was recovered")
        return s

    def _place_measurements(
        self, meas: list[Series], fit: Fitter, sources: list[SourceInfo]
    ) -> tuple[F64Array, grid.BoolArray, TimeJitter]:
        """``y`` on the grid (topics side by side), the rows a message made non-finite, and
        the jitter of the times of the messages on their own grid points against them."""
        samples = fit.samples
        y = np.full((samples, sum(s.values.shape[1] for s in meas)), np.nan)
        present_bad = np.zeros(samples, bool)
        col = 0
        deviation: list[F64Array] = []
        for s in meas:
            rows, own, info = fit.fit(s, "measurement")
            k = np.flatnonzero(own)
            deviation.append((grid.relative(s.times[rows[k]], fit.t0) - k * fit.ts_ns) / 1e9)
            w = s.values.shape[1]
            k = np.flatnonzero(rows >= 0)
            block = s.values[rows[k]]
            y[k, col : col + w] = block
            present_bad[k[~finite_rows(block)]] = True
            col += w
            self.notes.extend(placement_notes(info))
            sources.append(info)
        d = np.concatenate(deviation)
        # an exact sum of squares: what the streaming reader gets block by block
        jitter = TimeJitter(
            clock=self.clock,
            rms_s=math.sqrt(es.exact_sum(d * d) / d.size) if d.size else 0.0,
            max_s=float(np.max(np.abs(d))) if d.size else 0.0,
        )
        return y, present_bad, jitter

    def _place_extra(
        self, series: Series | None, role: Role, fit: Fitter, sources: list[SourceInfo]
    ) -> F64Array | None:
        """The controller state or the actuator on the grid (``None`` when not recovered)."""
        if series is None:
            return None
        if series.values.shape[0] == 0:
            key = "xc" if role == "controller_state" else "u"
            self.notes.append(f"no message on {series.topic} was recovered: {key} left out")
            return None
        rows, _, info = fit.fit(series, role)
        self.notes.extend(placement_notes(info))
        sources.append(info)
        if np.array_equal(rows, np.arange(fit.samples)):
            return series.values.copy()  # every grid point its own message, in order
        out = np.full((fit.samples, series.values.shape[1]), np.nan)
        k = np.flatnonzero(rows >= 0)
        out[k] = series.values[rows[k]]
        return out

    def _damage(
        self, usable: grid.BoolArray, nonfinite: int, sources: list[SourceInfo]
    ) -> DamageReport:
        return DamageReport(
            duplicate_messages=sum(s.duplicates for s in sources),
            outside_messages=sum(s.outside for s in sources),
            undecodable_messages=sum(s.undecodable for s in sources),
            off_grid_messages=sum(s.off_grid for s in sources),
            damaged=self.met.damaged,
            chunks_total=self.met.chunks_total,
            chunks_lost=self.met.chunks_lost,
            crc_failures=self.met.crc_failures,
            truncated=self.met.truncated,
            summary_intact=self.met.summary_intact,
            missing_ranges=tuple(grid.missing_ranges(usable)),
            nonfinite_samples=nonfinite,
            notes=tuple(one_line(n) for n in self.notes),
        )

    # -- pieces ------------------------------------------------------------------------------

    def _model_toml(self) -> str | None:
        data, problem = self.source.attachment(MODEL_ATTACHMENT)
        if data is not None:
            try:
                return data.decode("utf-8")
            except UnicodeDecodeError as exc:
                self.model_toml_problem = f"it is not UTF-8 text (byte {exc.start})"
                self.notes.append("model.toml attachment is not UTF-8: ignored")
                return None
        self.model_toml_problem = problem
        return None

    def _metadata(self) -> Mapping[str, Mapping[str, str]]:
        out: dict[str, Mapping[str, str]] = {}
        for name, record in self.source.metadata():
            if name in out:
                self.notes.append(f"metadata record {name!r} appears twice: first kept")
                continue
            out[name] = MappingProxyType(dict(record))
        return MappingProxyType(out)

    def _sample_time(
        self,
        given: float | None,
        first: Series,
        metadata: Mapping[str, Mapping[str, str]],
        model_toml: str | None,
        model_ts: float | None,
    ) -> tuple[float, SampleTimeSource]:
        if given is not None:
            return choose_sample_time(given, None, first.topic, metadata, model_toml, model_ts, [])
        median = grid.median_spacing_ns(first.times)
        spacing = None if median is None else median / 1e9
        steps = np.diff(np.sort(grid.unsigned(first.times)))
        values, counts = np.unique(steps[steps > 0].astype(np.int64), return_counts=True)
        return choose_sample_time(
            given,
            spacing,
            first.topic,
            metadata,
            model_toml,
            model_ts,
            self.notes,
            uncertainty=grid.spacing_uncertainty(values, counts.astype(np.int64)),
        )

    def _t0(self, first: Series, ts_ns: float, metadata: Mapping[str, Mapping[str, str]]) -> int:
        line = grid.timeline(first.times, ts_ns)
        self.line = line
        if line.outliers:
            self.notes.append(
                f"{line.outliers} messages on {first.topic} lie more than "
                f"{grid.MAX_GAP_SAMPLES} samples away from the others: outside the grid"
            )
        ids = self.source.topic_ids(first.topic)
        return choose_t0(line.t0, ts_ns, metadata, self.met.lost_spans, ids, self.notes)

    def _samples(self, ref: Series, meas: list[Series], t0: int, ts_ns: float) -> int:
        end = int(grid.grid_index(np.array([self.line.last], np.uint64), t0, ts_ns)[0])
        reach = end + grid.MAX_GAP_SAMPLES
        others = []
        for s in meas:
            if s is ref:
                continue
            k = grid.grid_index(s.times, t0, ts_ns)
            k = k[k <= reach]
            if k.size:
                others.append(int(k.max()))
        ids = self.source.topic_ids(ref.topic)
        return grid_samples(
            end,
            others,
            sum(s.values.shape[0] for s in meas) + (0 if ref in meas else ref.times.size),
            t0,
            ts_ns,
            self.met.lost_spans,
            ids,
        )

    def _window(
        self, start: float | None, end: float | None, ts: float, samples: int
    ) -> tuple[int, int]:
        return window(start, end, ts, samples)

    def _channels(self) -> tuple[ChannelInfo, ...]:
        return self.source.channels()


def check_align(rule: str) -> grid.AlignRule:
    """``rule`` if it is one of :data:`.grid.ALIGN_RULES`."""
    for r in grid.ALIGN_RULES:
        if rule == r:
            return r
    raise LogError(
        f"expected one of {', '.join(grid.ALIGN_RULES)}, got {rule!r}", parameter="align"
    )


#: An aligned channel whose period is within this fraction of the sample time of the grid
#: is at the grid's rate: its messages more than Ts/4 from their grid points are counted
#: as off the grid (at any other rate they are off it by nature).
SAME_RATE = 0.25


class Fitter:
    """Puts a channel's messages on the grid ``t0 + k Ts``, ``0 <= k < samples``: the grid
    topic's on their own grid points (:func:`.grid.place`: the first per point kept), any
    other by ``rule`` (:func:`.grid.align`); with what that cost, per channel, on the
    window ``[lo, hi)`` (the streaming reader finds the same per channel with
    :class:`.streamgrid.ChannelPass`)."""

    def __init__(
        self,
        t0: int,
        ts_ns: float,
        samples: int,
        lo: int,
        hi: int,
        rule: grid.AlignRule,
        ref: Series | None,
    ) -> None:
        self.t0, self.ts_ns, self.samples, self.lo, self.hi = t0, ts_ns, samples, lo, hi
        self.rule = rule
        self.ref = ref

    def fit(
        self, s: Series, role: Role, *, is_grid: bool | None = None
    ) -> tuple[I64Array, grid.BoolArray, SourceInfo]:
        """``(rows, own, info)``: the row of ``s`` each grid point takes (-1: none), whether
        that message lies on the grid point itself, and the :class:`SourceInfo`.
        ``is_grid``: whether ``s`` is the grid topic (default: whether it is ``ref``)."""
        t = grid.timing(s.times)
        ts_ns = self.ts_ns
        if s is self.ref if is_grid is None else is_grid:
            p = grid.place(s.times, self.t0, ts_ns, self.samples)
            rows = grid.placed_rows(p, self.samples)
            own = rows >= 0
            how: Alignment = "grid"
            duplicates, unused, outside, off_grid = p.duplicates, 0, p.outside, p.off_grid
        else:
            a = grid.align(s.times, self.t0, ts_ns, self.samples, self.rule, t.period_ns, t.gap_ns)
            rows, own, how = a.rows, a.own, self.rule
            same = t.period_ns is not None and abs(t.period_ns - ts_ns) <= SAME_RATE * ts_ns
            duplicates, unused, outside = 0, a.unused, a.outside
            off_grid = a.off_grid if same else 0
        missing = int(np.count_nonzero(rows[self.lo : self.hi] < 0))
        info = SourceInfo(
            role=role,
            topic=s.topic,
            field=s.field,
            width=int(s.values.shape[1]),
            messages=int(s.values.shape[0]),
            fast=s.fast,
            undecodable=s.undecodable,
            duplicates=duplicates,
            outside=outside,
            off_grid=off_grid,
            field_inferred=s.field_inferred,
            labels=s.labels,
            units=s.units,
            alignment=how,
            unused=unused,
            missing_samples=missing,
            period_s=None if t.period_ns is None else t.period_ns / 1e9,
            jitter_rms_s=t.jitter_rms_ns / 1e9,
            jitter_max_s=t.jitter_max_ns / 1e9,
            dropouts=t.dropouts,
            dropout_messages=t.dropout_messages,
        )
        return rows, own, info


def placement_notes(s: SourceInfo) -> list[str]:
    """The notes of the messages of one channel that did not become a sample as such."""
    out = []
    if s.duplicates:
        out.append(
            f"{s.duplicates} messages on {s.topic} share a grid point with an earlier "
            "one: the first kept"
        )
    if s.outside:
        out.append(f"{s.outside} messages on {s.topic} fall outside the sample grid")
    if s.off_grid:
        out.append(f"{s.off_grid} messages on {s.topic} are more than Ts/4 off their grid point")
    return out


def choose_sample_time(
    given: float | None,
    spacing: float | None,
    topic: str,
    metadata: Mapping[str, Mapping[str, str]],
    model_toml: str | None,
    model_ts: float | None,
    notes: list[str],
    *,
    uncertainty: float = 0.0,
) -> tuple[float, SampleTimeSource]:
    """The sample time and where it came from (:class:`ReadOptions`): ``given``, else the
    first stated value that fits the nanosecond clock (:data:`~confaudit.limits.MIN_SAMPLE_TIME`
    to :data:`~confaudit.limits.MAX_SAMPLE_TIME`) and agrees with ``spacing`` (the median
    positive spacing of the first measurement topic's log times, seconds), else
    ``spacing`` itself, which must fit the clock too.

    A stated value agrees when it is within :data:`SAMPLE_TIME_RTOL` of ``spacing``, or
    within ``uncertainty`` (s, :func:`.grid.spacing_uncertainty`): the median of times
    that jitter is itself only known to within a few of its standard errors."""
    if given is not None:
        return check_sample_time(given, error=LogError, parameter="sample_time"), "argument"
    for source, raw in stated_sample_times(metadata, model_toml, model_ts):
        if raw is None:
            continue
        try:
            value = float(raw)
        except (TypeError, ValueError, OverflowError):
            notes.append(f"sample_time in {source} is not a number: ignored")
            continue
        if not (math.isfinite(value) and value > 0):
            notes.append(f"sample_time in {source} is not positive: ignored")
        elif not MIN_SAMPLE_TIME <= value <= MAX_SAMPLE_TIME:
            notes.append(
                f"sample_time {value:g} in {source} does not fit the nanosecond clock: ignored"
            )
        elif spacing is not None and abs(value - spacing) > max(
            SAMPLE_TIME_RTOL * value, uncertainty
        ):
            notes.append(
                f"sample_time {value} in {source} disagrees with the message spacing "
                f"{spacing}: ignored"
            )
        else:
            return value, source
    if spacing is None or spacing <= 0:
        raise LogError(
            f"cannot tell the sample time from {topic} (fewer than two distinct log times): give it"
        )
    if not MIN_SAMPLE_TIME <= spacing <= MAX_SAMPLE_TIME:
        raise LogError(
            f"the messages on {topic} are {spacing:g} s apart, which is no sample "
            f"time (between {MIN_SAMPLE_TIME:g} s and {MAX_SAMPLE_TIME:g} s): give it",
            fix="sample_time",
        )
    return spacing, "message spacing"


def choose_t0(
    t_first: int,
    ts_ns: float,
    metadata: Mapping[str, Mapping[str, str]],
    lost_spans: Sequence[LostSpan],
    ids: set[int],
    notes: list[str],
) -> int:
    """Log time of grid point 0: ``t_first`` (the phase of the first measurement topic's
    timeline, :func:`.grid.timeline`), moved back by the whole samples a lost chunk held
    before it (one within :data:`.grid.MAX_GAP_SAMPLES` samples), or the recorder's exact
    ``t0_ns``."""
    reach = grid.MAX_GAP_SAMPLES * ts_ns
    earlier = [
        span.start_time
        for span in lost_spans
        if t_first - reach <= span.start_time < t_first
        and (not span.channels or span.channels & ids)
    ]
    t0 = t_first
    if earlier:
        # A lost chunk held earlier samples: extend the grid back by whole samples.
        back = round((t_first - min(earlier)) / ts_ns)
        t0 = t_first - round(back * ts_ns)
        if back:
            notes.append(f"{back} samples before the first recovered one were lost")
    stated = metadata.get(METADATA_NAME, {}).get("t0_ns")
    # a log time: at most 20 ASCII digits of an unsigned 64-bit integer ("-5", "²" is none)
    digits = stated is not None and len(stated) <= 20 and stated.isascii() and stated.isdigit()
    exact = int(stated) if digits and stated is not None else -1
    if 0 <= exact < 1 << 64 and abs(exact - t0) < ts_ns / 4:
        t0 = exact  # the recorder's exact t0 removes the nanosecond rounding
    return t0


def grid_samples(
    end: int,
    others: Sequence[int],
    messages: int,
    t0: int,
    ts_ns: float,
    lost_spans: Sequence[LostSpan],
    ids: set[int],
) -> int:
    """Grid points up to ``end`` (the last grid point of the first measurement topic's
    timeline), or a little later where another measurement topic (``others``: the last
    grid point of each that lies within :data:`.grid.MAX_GAP_SAMPLES` of ``end``) or a
    lost chunk that held measurements goes on; never to a log time far beyond."""
    reach = end + grid.MAX_GAP_SAMPLES
    last = max([end, *(k for k in others if k <= reach)])
    for span in lost_spans:
        if not span.channels or span.channels & ids:
            k_end = int(grid.grid_index(np.array([span.end_time], np.uint64), t0, ts_ns)[0])
            if k_end <= reach:
                last = max(last, k_end)
    samples = last + 1
    if samples < 1 or samples > 10 * messages + 1_000_000:
        raise LogError(
            f"sample grid of {samples} points for {messages} measurement messages: "
            "log times or the sample time are implausible"
        )
    return samples


def _finite(v: float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond a float
        return False


def window(start: float | None, end: float | None, ts: float, samples: int) -> tuple[int, int]:
    """Grid points ``[lo, hi)`` of the time window ``[start, end]`` (seconds from ``t0``)."""
    for name, v in (("start", start), ("end", end)):
        real = isinstance(v, int | float) and not isinstance(v, bool)
        if v is not None and not (real and _finite(v)):
            raise LogError(f"must be a finite number of seconds, not {v!r}", parameter=name)
    # a window edge beyond the grid (1e308 s) is the grid's edge: the division may be
    # infinite, so it is clipped before it becomes an integer
    lo = 0 if start is None else math.ceil(min(max(start / ts - 1e-9, 0.0), samples))
    hi = samples if end is None else math.floor(min(max(end / ts + 1e-9, -1.0), samples)) + 1
    hi = min(samples, hi)
    if hi <= lo:
        raise LogError(
            f"time window [{start}, {end}] s holds no samples (the log spans 0 to "
            f"{(samples - 1) * ts:g} s)"
        )
    return lo, hi


def stated_sample_times(
    metadata: Mapping[str, Mapping[str, str]], model_toml: str | None, model_ts: float | None
) -> list[tuple[SampleTimeSource, Any]]:
    """The sample times the log's metadata, its ``model.toml`` attachment and the model
    state, in the order :func:`choose_sample_time` tries them (raw: ``None`` when absent)."""
    return [
        ("metadata", metadata.get(METADATA_NAME, {}).get("sample_time")),
        ("model.toml", _toml_sample_time(model_toml)),
        ("model", model_ts),
    ]


def states_a_sample_time(
    metadata: Mapping[str, Mapping[str, str]], model_toml: str | None, model_ts: float | None
) -> bool:
    """Whether one of :func:`stated_sample_times` is a number that fits the clock (one
    :func:`choose_sample_time` may take, if the spacing bears it out)."""
    for _, raw in stated_sample_times(metadata, model_toml, model_ts):
        try:
            value = float(raw)
        except (TypeError, ValueError, OverflowError):
            continue
        if MIN_SAMPLE_TIME <= value <= MAX_SAMPLE_TIME:
            return True
    return False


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
