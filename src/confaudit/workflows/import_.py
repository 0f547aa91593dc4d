"""``confaudit import``: arrays from a ``.mat``/``.npz``/``.csv`` file into a log of our layout.

The arrays named for ``y``, ``xc``, ``u`` and ``x`` are found in the file
(:mod:`confaudit.logs.arrayfiles`), each turned into a ``(samples, channels)`` matrix, and
written by :func:`confaudit.logs.write.write_arrays` with the ``confaudit`` metadata
naming the source file and its SHA-256 (and ``y_offset`` when the operating point is
known; docs/log-layout.md).

With a time column (``time_column``, in ``time_unit``) the rows need not be evenly spaced
and the signals may come from several files, each with its own time column: the grid is
the measurement's own times (the first file holding a ``y`` name; sample time: the one
given, else the model's, else their median spacing), each ``y`` row on its grid point
``round((t - t0)/Ts)`` -- grid points without a row are gaps, kept as missing samples --
and every other file's columns brought onto that grid by the alignment rule
(:func:`confaudit.logs.grid.align`, ``hold`` or ``nearest``), as ``audit`` does for topics
at different rates.

Orientation: a 2-D array may be stored samples x channels or channels x samples; the
axis whose length is the sample count common to every chosen array is time. When both
axes would do (a square array, or arrays that share both lengths) the longer axis is
taken as time -- logs have more samples than channels -- and rows are samples for a
square array; the choice is said in the output, one line per array. Non-finite entries
are kept as gaps: the row of that signal becomes NaN, and the count is reported.

I/O only; no mathematics.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from confaudit._atomic import atomic_path
from confaudit._validate import FloatArray, finite_rows
from confaudit.errors import ConfauditError, ImportDataError, OutputError, RecordError
from confaudit.limits import check_array_rows
from confaudit.logs import grid
from confaudit.logs.arrayfiles import ArrayFile, RawArray
from confaudit.logs.assemble import check_align
from confaudit.logs.fastpath import I64Array
from confaudit.logs.grid import AlignRule
from confaudit.logs.importmeta import y_offset_text
from confaudit.logs.schemas import Encoding
from confaudit.logs.sources import open_arrays
from confaudit.logs.write import CREATED_BY_IMPORT, WriteResult, write_arrays
from confaudit.model.records import Model

Role = Literal["y", "xc", "u", "x"]
#: Roles in the order their options are listed; the topic of each is in logs.write.TOPICS.
ROLES: tuple[Role, ...] = ("y", "xc", "u", "x")
Orientation = Literal["samples x channels", "channels x samples", "vector", "column"]
TimeUnit = Literal["s", "ms", "us", "ns"]
#: Nanoseconds per unit of a time column.
TIME_UNITS: dict[TimeUnit, int] = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
_MAX_NS = (1 << 64) - 1


@dataclass(frozen=True)
class Part:
    """One array (or csv column) of a signal and how it was read."""

    name: str
    shape: tuple[int, ...]
    orientation: Orientation
    channels: int


@dataclass(frozen=True, eq=False)
class Signal:
    """A signal of the log: ``values`` is ``(samples, channels)``, NaN rows at the gaps."""

    role: Role
    parts: tuple[Part, ...]
    values: FloatArray
    gaps: int

    def labels(self) -> list[str]:
        """The components' names: an array's name, indexed when it has several columns."""
        out: list[str] = []
        for p in self.parts:
            out += [p.name] if p.channels == 1 else [f"{p.name}[{i}]" for i in range(p.channels)]
        return out


@dataclass(frozen=True, eq=False)
class ImportedData:
    """The chosen arrays of a file (or, joined on time, of several: ``sources``), oriented
    and checked; ready to be written as a log."""

    source: ArrayFile
    samples: int
    signals: dict[Role, Signal]
    notes: tuple[str, ...] = field(default=())
    sources: tuple[ArrayFile, ...] = field(default=())

    def describe(self) -> list[str]:
        """One line per array: which role, its stored shape and how it was read."""
        lines = []
        for role, sig in self.signals.items():
            for p in sig.parts:
                shape = " x ".join(map(str, p.shape))
                lines.append(
                    f"{role:<2} <- {p.name}: {shape} ({p.orientation}), {p.channels} channel"
                    + ("s" if p.channels != 1 else "")
                )
            if sig.gaps:
                lines.append(
                    f"{role:<2}    {sig.gaps} samples with non-finite values, kept as gaps (NaN)"
                )
        return lines + list(self.notes)


@dataclass(frozen=True, eq=False)
class ImportReport:
    """What ``import`` wrote."""

    data: ImportedData
    target: str
    written: WriteResult
    y_offset: FloatArray | None
    sample_time: float
    t0_ns: int


def select_signals(source: ArrayFile, selection: Mapping[Role, Sequence[str]]) -> ImportedData:
    """Find, check and orient the arrays of ``selection`` (role -> names, concatenated).

    Raises
    ------
    ImportDataError
        No ``y``; a name missing from the file or chosen twice; an array that is not
        numeric, is complex, empty, a scalar or more than 2-D; arrays of different lengths.
    """
    if not selection.get("y"):
        raise ImportDataError(
            "not given: name the measurement array(s) or column(s)", parameter="y"
        )
    chosen: dict[str, Role] = {}
    raw: dict[Role, list[tuple[str, RawArray]]] = {}
    for role in ROLES:
        for name in selection.get(role, ()):
            if name in chosen:
                raise ImportDataError(
                    f"{source.name}: {name!r} is chosen twice (as {chosen[name]} and as {role})"
                )
            chosen[name] = role
            raw.setdefault(role, []).append((name, _numeric(source, name)))
    samples, notes = _sample_count(source, raw)
    signals: dict[Role, Signal] = {}
    for role, arrays in raw.items():
        parts, blocks = [], []
        for name, a in arrays:
            block, orientation = _orient(a, samples, source.kind == "csv")
            parts.append(Part(name, tuple(a.shape), orientation, int(block.shape[1])))
            blocks.append(block)
        values = np.hstack(blocks).astype(np.float64)
        bad = ~finite_rows(values)
        values[bad] = np.nan  # a gap is a whole row: the reader treats it so anyway
        signals[role] = Signal(role, tuple(parts), values, int(bad.sum()))
    return ImportedData(source, samples, signals, tuple(notes))


def _numeric(source: ArrayFile, name: str) -> RawArray:
    a = source.array(name)
    what = "column" if source.kind == "csv" else "array"
    if not isinstance(a, np.ndarray) or a.dtype.kind not in "biuf":
        kind = "complex" if isinstance(a, np.ndarray) and a.dtype.kind == "c" else "not numeric"
        dtype = f"dtype {a.dtype}" if isinstance(a, np.ndarray) else type(a).__name__
        if isinstance(a, np.ndarray) and a.dtype.kind in "OV":
            dtype = "a MATLAB cell or struct, or Python objects"
        raise ImportDataError(f"{source.name}: {what} {name!r} is {kind} ({dtype})")
    if a.size == 0:
        raise ImportDataError(f"{source.name}: {what} {name!r} is empty (shape {a.shape})")
    if a.size == 1:
        shape = " x ".join(map(str, a.shape)) or "0-d"
        raise ImportDataError(f"{source.name}: {what} {name!r} is a scalar ({shape}), not a signal")
    if a.ndim > 2:
        raise ImportDataError(
            f"{source.name}: {what} {name!r} has {a.ndim} dimensions {a.shape}; a signal is a "
            "vector or a 2-D array (samples x channels or channels x samples)"
        )
    return a


def _sample_count(
    source: ArrayFile, raw: Mapping[Role, list[tuple[str, RawArray]]]
) -> tuple[int, list[str]]:
    arrays = [(role, name, a) for role, items in raw.items() for name, a in items]
    common = _lengths(arrays[0][2])
    for _, _, a in arrays[1:]:
        common &= _lengths(a)
    if not common:
        shapes = ", ".join(
            f"{role} {name} ({' x '.join(map(str, a.shape))})" for role, name, a in arrays
        )
        raise ImportDataError(
            f"{source.name}: the arrays have different lengths (no common sample count): {shapes}"
        )
    samples = max(common)
    notes = []
    if len(common) > 1:
        notes.append(
            f"note: the arrays share the lengths {sorted(common)}; the longer ({samples}) is "
            "taken as the sample count"
        )
    return samples, notes


def _lengths(a: RawArray) -> set[int]:
    """Possible sample counts: a vector (also MATLAB's 1 x N and N x 1) has its length."""
    if a.ndim == 1 or min(a.shape) == 1:
        return {int(a.size)}
    return {int(n) for n in a.shape}


def _orient(a: RawArray, samples: int, csv: bool) -> tuple[RawArray, Orientation]:
    if a.ndim == 1 or min(a.shape) == 1:
        return a.reshape(-1, 1), "column" if csv else "vector"
    if a.shape[0] == samples:
        return a, "samples x channels"
    return a.T, "channels x samples"


@dataclass(frozen=True, eq=False)
class TimedData:
    """Signals joined on their time columns: the data, its grid's sample time and ``t0``."""

    data: ImportedData
    sample_time: float
    t0_ns: int


def time_ns(source: ArrayFile, column: str, unit: TimeUnit, start_ns: int) -> I64Array:
    """The time column of ``source`` as nanoseconds after ``start_ns``.

    Raises
    ------
    ImportDataError
        A missing, non-numeric or non-finite column, or times beyond uint64 ns.
    """
    if unit not in TIME_UNITS:
        raise ImportDataError(
            f"expected one of {', '.join(TIME_UNITS)}, got {unit!r}", parameter="time_unit"
        )
    a = _numeric(source, column)
    if a.ndim != 1 and min(a.shape) != 1:
        raise ImportDataError(f"{source.name}: time {column!r} is not a vector {a.shape}")
    t = np.asarray(a, dtype=np.float64).reshape(-1)
    bad = int(np.count_nonzero(~np.isfinite(t)))
    if bad:
        raise ImportDataError(f"{source.name}: time {column!r} has {bad} non-finite entries")
    ns = t * TIME_UNITS[unit] + start_ns
    if ns.min() < 0 or ns.max() >= 2.0**63:
        raise ImportDataError(
            f"{source.name}: time {column!r} lies before 1970 or beyond 2^63 ns "
            f"(the start time plus the column, in {unit})"
        )
    return np.rint(ns).astype(np.int64)


def select_timed(
    sources: Sequence[ArrayFile],
    selection: Mapping[Role, Sequence[str]],
    *,
    time_column: str,
    time_unit: TimeUnit,
    sample_time: float | None,
    start_ns: int,
    align: AlignRule,
) -> TimedData:
    """The signals of ``selection`` found in ``sources`` (a name in the first file that has
    it) joined on their time columns onto the measurement's grid (module docstring).

    Raises
    ------
    ImportDataError
        No ``y``; a name in no file or chosen twice; a time column missing or unusable;
        an array whose length is not its file's number of times; fewer than two distinct
        times to tell the sample time from.
    """
    if not selection.get("y"):
        raise ImportDataError(
            "not given: name the measurement array(s) or column(s)", parameter="y"
        )
    chosen: dict[str, Role] = {}
    times: dict[int, I64Array] = {}
    # per role, its blocks in order: (file index, name, oriented array, stored shape)
    blocks: dict[Role, list[tuple[int, str, RawArray, Part]]] = {}
    for role in ROLES:
        for name in selection.get(role, ()):
            if name == time_column:
                raise ImportDataError(f"{name!r} is the time column, not a signal")
            if name in chosen:
                raise ImportDataError(f"{name!r} is chosen twice (as {chosen[name]} and as {role})")
            chosen[name] = role
            i = next((i for i, f in enumerate(sources) if name in f.shapes), None)
            if i is None:
                listing = "; ".join(f"{f.name}: {f.listing()}" for f in sources)
                raise ImportDataError(f"no file has {name!r} ({listing})")
            f = sources[i]
            if i not in times:
                times[i] = time_ns(f, time_column, time_unit, start_ns)
            a = _numeric(f, name)
            n = int(times[i].size)
            if n not in _lengths(a):
                raise ImportDataError(
                    f"{f.name}: {name!r} ({' x '.join(map(str, a.shape))}) has not one row "
                    f"per time of {time_column!r} ({n})"
                )
            block, orientation = _orient(a, n, f.kind == "csv")
            part = Part(name, tuple(a.shape), orientation, int(block.shape[1]))
            blocks.setdefault(role, []).append((i, name, block, part))
    first = blocks["y"][0][0]
    t_ref = times[first]
    spacing = grid.median_spacing_ns(t_ref)
    if sample_time is None:
        if spacing is None:
            raise ImportDataError(
                f"{sources[first].name}: fewer than two distinct times in {time_column!r} to "
                "tell the sample time from: give it",
                parameter="sample_time",
            )
        sample_time = spacing / 1e9
    ts_ns = float(sample_time) * 1e9
    t0 = int(t_ref.min())
    k_ref = grid.grid_index(t_ref, t0, ts_ns)
    samples = int(k_ref.max()) + 1
    check_array_rows(samples, ImportDataError)
    notes: list[str] = []
    rows_of: dict[int, I64Array] = {}
    for i, t in times.items():
        if i == first:
            p = grid.place(t, t0, ts_ns, samples)
            rows_of[i] = grid.placed_rows(p, samples)
            if p.duplicates:
                notes.append(
                    f"note: {p.duplicates} rows of {sources[i].name} share a grid point with "
                    "an earlier one: the first kept"
                )
        else:
            rate = grid.timing(t)
            fitted = grid.align(t, t0, ts_ns, samples, align, rate.period_ns, rate.gap_ns)
            rows_of[i] = fitted.rows
            if fitted.outside:
                notes.append(
                    f"note: {fitted.outside} rows of {sources[i].name} lie outside the grid of "
                    f"{sources[first].name}"
                )
    missing = int(np.count_nonzero(rows_of[first] < 0))
    if missing:
        notes.append(
            f"note: {missing} grid points at Ts = {sample_time:g} s have no row of "
            f"{sources[first].name}: kept as missing samples"
        )
    signals: dict[Role, Signal] = {}
    for role, items in blocks.items():
        cols = []
        for i, _, block, _ in items:
            rows = rows_of[i]
            out = np.full((samples, block.shape[1]), np.nan)
            k = np.flatnonzero(rows >= 0)
            out[k] = np.asarray(block, dtype=np.float64)[rows[k]]
            cols.append(out)
        values = np.hstack(cols)
        bad = ~finite_rows(values)
        values[bad] = np.nan
        signals[role] = Signal(role, tuple(x[3] for x in items), values, int(bad.sum()))
    used = tuple(sources[i] for i in sorted(times))
    data = ImportedData(sources[first], samples, signals, tuple(notes), used)
    return TimedData(data, float(sample_time), t0)


def parse_values(text: str, option: str) -> tuple[float, ...]:
    """``V[,V...]`` as finite floats (``--y-offset``)."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise ImportDataError(f"{option}: {part.strip()!r} is not a number") from None
        if not np.isfinite(v):
            raise ImportDataError(f"{option}: {part.strip()!r} is not a finite number")
        out.append(v)
    return tuple(out)


def parse_start_time(text: str) -> int:
    """``--start-time``: nanoseconds since the Unix epoch, or an ISO 8601 time (UTC if naive)."""
    t = text.strip()
    if t.isdigit():
        ns = int(t)
    else:
        try:
            when = dt.datetime.fromisoformat(t)
        except ValueError:
            raise ImportDataError(
                f"{text!r} is neither an ISO 8601 time "
                "(e.g. 2024-05-01T12:00:00Z) nor an integer number of nanoseconds",
                parameter="start_time",
            ) from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.UTC)
        d = when - _EPOCH
        ns = (d.days * 86_400 + d.seconds) * 1_000_000_000 + d.microseconds * 1000
    if not 0 <= ns <= _MAX_NS:
        raise ImportDataError(
            f"{text!r} is before 1970 or beyond uint64 ns", parameter="start_time"
        )
    return ns


def resolve_y_offset(
    given: Sequence[float] | None, n_y: int, model: Model | None
) -> FloatArray | None:
    """The operating point to store: ``--y-offset`` (one value is used for every channel),
    else the attached model's; the two must agree when both are known."""
    offset = None
    if given is not None:
        values = list(given)
        if len(values) == 1:
            values = values * n_y
        if len(values) != n_y:
            raise ImportDataError(
                f"{len(values)} values for {n_y} channels of y", parameter="y_offset"
            )
        offset = np.array(values, dtype=np.float64)
    own = None if model is None else model.controller.y_offset
    if own is not None:
        if offset is not None and (own.shape != offset.shape or not np.allclose(own, offset)):
            raise ImportDataError(
                f"{offset.tolist()} differs from the model's y_offset {own.tolist()}",
                parameter="y_offset",
            )
        offset = np.array(own) if offset is None else offset
    return offset


def import_file(
    path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    target: str | os.PathLike[str],
    *,
    selection: Mapping[Role, Sequence[str]],
    sample_time: float | None,
    t0_ns: int = 0,
    y_offset: Sequence[float] | None = None,
    encoding: Encoding = Encoding.PROTOBUF,
    model: Model | None = None,
    force: bool = False,
    time_column: str | None = None,
    time_unit: TimeUnit = "s",
    align: AlignRule = "hold",
) -> ImportReport:
    """Read the array file at ``path`` (with ``time_column``, one or several files joined
    on time) and write the log ``target`` atomically.

    Without a time column, ``sample_time`` is required unless ``model`` (to be attached)
    gives it: array files do not say how far apart their samples are. With one, rows are
    placed by their times (module docstring) and ``t0_ns`` is the time the column's zero
    stands for.

    Raises
    ------
    ImportDataError
        Anything wrong with the file, the selection or the options.
    OutputError
        ``target`` exists (without ``force``) or cannot be written.
    """
    paths = [path] if isinstance(path, str | os.PathLike) else list(path)
    if not paths:
        raise ImportDataError("no file given")
    files = [open_arrays(p) for p in paths]  # first: a log is told to be audited directly
    if time_column is not None:
        if sample_time is None and model is not None:
            sample_time = model.sample_time
        if sample_time is not None and not (np.isfinite(sample_time) and sample_time > 0):
            raise ImportDataError(
                f"must be a positive number of seconds, not {sample_time}",
                parameter="sample_time",
            )
        timed = select_timed(
            files,
            selection,
            time_column=time_column,
            time_unit=time_unit,
            sample_time=sample_time,
            start_ns=t0_ns,
            align=check_align(align),
        )
        return _write(
            timed.data, target, timed.sample_time, timed.t0_ns, y_offset, encoding, model, force
        )
    if len(files) > 1:
        raise ImportDataError(
            f"{len(files)} files are joined on their times: name the time column",
            parameter="time_column",
        )
    source = files[0]
    if sample_time is None:
        if model is None:
            raise ImportDataError(
                "not given, and an array file does not say how far apart its samples are",
                parameter="sample_time",
            )
        sample_time = model.sample_time
    if not (np.isfinite(sample_time) and sample_time > 0):
        raise ImportDataError(
            f"must be a positive number of seconds, not {sample_time}", parameter="sample_time"
        )
    data = select_signals(source, selection)
    return _write(data, target, float(sample_time), t0_ns, y_offset, encoding, model, force)


def _write(
    data: ImportedData,
    target: str | os.PathLike[str],
    sample_time: float,
    t0_ns: int,
    y_offset: Sequence[float] | None,
    encoding: Encoding,
    model: Model | None,
    force: bool,
) -> ImportReport:
    """Write ``data`` as the log ``target``, atomically."""
    source = data.source
    n_y = int(data.signals["y"].values.shape[1])
    offset = resolve_y_offset(y_offset, n_y, model)
    gaps = sum(s.gaps for s in data.signals.values())
    if Encoding(encoding) is Encoding.JSON and gaps:
        raise ImportDataError(
            f"json cannot carry the {gaps} gaps (NaN) of these data: use protobuf or ros2",
            parameter="encoding",
        )
    extra = {"source_file": source.name, "source_sha256": source.sha256}
    joined = [f for f in data.sources if f is not source]
    if joined:
        # the files joined on time besides the measurement's: [[name, sha256], ...]
        extra["joined_files"] = json.dumps([[f.name, f.sha256] for f in joined])
    if offset is not None:
        extra["y_offset"] = y_offset_text(offset)
    try:
        with atomic_path(Path(target), force=force) as tmp, open(tmp, "wb") as fh:
            written = write_arrays(
                fh,
                {role: s.values for role, s in data.signals.items()},
                sample_time=float(sample_time),
                t0_ns=t0_ns,
                encoding=Encoding(encoding),
                model=model,
                created_by=CREATED_BY_IMPORT,
                extra_metadata=extra,
                labels={role: s.labels() for role, s in data.signals.items()},
            )
            fh.flush()
            os.fsync(fh.fileno())
    except RecordError as exc:
        raise ImportDataError(str(exc)) from None
    except ConfauditError:
        raise
    except OSError as exc:
        raise OutputError(f"{target}: cannot write the log ({exc.strerror or exc})") from None
    return ImportReport(data, str(target), written, offset, float(sample_time), t0_ns)
