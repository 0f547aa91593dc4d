"""``confaudit import``: arrays from a ``.mat``/``.npz``/``.csv`` file into a log of our layout.

The arrays named for ``y``, ``xc``, ``u`` and ``x`` are found in the file
(:mod:`confaudit.logs.arrayfiles`), each turned into a ``(samples, channels)`` matrix, and
written by :func:`confaudit.logs.write.write_arrays` with the ``confaudit`` metadata
naming the source file and its SHA-256 (and ``y_offset`` when the operating point is
known; docs/log-layout.md).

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
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from confaudit._atomic import atomic_path
from confaudit._validate import FloatArray, finite_rows
from confaudit.errors import ConfauditError, ImportDataError, OutputError, RecordError
from confaudit.logs.arrayfiles import ArrayFile, RawArray
from confaudit.logs.importmeta import y_offset_text
from confaudit.logs.schemas import Encoding
from confaudit.logs.sources import open_arrays
from confaudit.logs.write import CREATED_BY_IMPORT, WriteResult, write_arrays
from confaudit.model.records import Model

Role = Literal["y", "xc", "u", "x"]
#: Roles in the order their options are listed; the topic of each is in logs.write.TOPICS.
ROLES: tuple[Role, ...] = ("y", "xc", "u", "x")
Orientation = Literal["samples x channels", "channels x samples", "vector", "column"]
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
    """The chosen arrays of a file, oriented and checked; ready to be written as a log."""

    source: ArrayFile
    samples: int
    signals: dict[Role, Signal]
    notes: tuple[str, ...] = field(default=())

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
    path: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    selection: Mapping[Role, Sequence[str]],
    sample_time: float | None,
    t0_ns: int = 0,
    y_offset: Sequence[float] | None = None,
    encoding: Encoding = Encoding.PROTOBUF,
    model: Model | None = None,
    force: bool = False,
) -> ImportReport:
    """Read the array file at ``path`` and write the log ``target`` atomically.

    ``sample_time`` is required unless ``model`` (to be attached) gives it: array files
    do not say how far apart their samples are.

    Raises
    ------
    ImportDataError
        Anything wrong with the file, the selection or the options.
    OutputError
        ``target`` exists (without ``force``) or cannot be written.
    """
    source = open_arrays(path)  # first: a log given to import is told to be audited directly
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
    n_y = int(data.signals["y"].values.shape[1])
    offset = resolve_y_offset(y_offset, n_y, model)
    gaps = sum(s.gaps for s in data.signals.values())
    if Encoding(encoding) is Encoding.JSON and gaps:
        raise ImportDataError(
            f"json cannot carry the {gaps} gaps (NaN) of these data: use protobuf or ros2",
            parameter="encoding",
        )
    extra = {"source_file": source.name, "source_sha256": source.sha256}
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
