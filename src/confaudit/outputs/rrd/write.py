"""A Rerun ``.rrd`` recording of an audit: the traces, to scroll through in ``rerun OUT.rrd``.

Written with an explicit :class:`rerun.RecordingStream` (no global recording, no
viewer), in bulk (``send_columns``, :data:`BLOCK` rows per call), on three timelines:
``k`` (sequence: the sample index), ``t`` (duration since the log's start, ``k * Ts``)
and ``log_time`` (timestamp: the log's own clock, ``t0 + round(k Ts)`` in ns, the log
time of grid point ``k`` as the audit MCAP has it; rows at or past ``2**63`` ns have no
``log_time``), so that a recording lines up with its log.
Entities (:mod:`.entities`)::

    /verdict                           static Markdown: the report's text, no plots
    /log/y, /log/xc                    the measurements and the logged controller state
    /estimators/NAME/error             xc - xc^ per component
    /estimators/NAME/band              +-sqrt(diag Sc(k)) per component (kalman, observer)
    /estimators/NAME/estimate          xc^
    /estimators/NAME/log10_error       log10 ||xc - xc^|| (exact zeros at ZERO_LOG10)
    /estimators/NAME/log10_band        log10 sqrt(tr Sc(k))
    /estimators/NAME/innovation, /nis  the predictor's innovation and its NIS
    /estimators/NAME/actuator_error    u - u^, only when the log has no xc

Detail. ``lean`` (the default) writes each entity from the audit's decimated traces
(:class:`~confaudit.audit.analyse.AuditSeries`), in bounded size: at full resolution where
that is cheap -- a log of at most :data:`~confaudit.maths.decimate.BUCKETS` samples, or a
series that changes at few samples (a band that froze once the gain converged, an error
that is exactly zero, an estimate stopped at its overflow: the first and last row of
every run of identical rows, so the value at every ``k`` is still the latest logged at or
before it, and the held value again at least every :data:`MAX_GAP` of the log, so that
the viewer draws a flat run flat at every zoom) -- and otherwise as the envelope of its buckets, each bucket's minimum at its
first sample and its maximum at its last (the line then fills the band the samples
span). ``full`` writes every sample of every entity (:class:`RrdStream`, fed during the
audit, so also in bounded memory).

Missing and infinite values. A row where any component is NaN (a gap) or infinite (a
diverged estimate) is logged as an *empty* batch, which the viewer draws as a break;
nothing non-finite is written.

The file is written under a temporary name beside the target, the blueprint sent last
(it depends on what the audit found), the stream flushed and disconnected (the footer
written), then renamed (:mod:`confaudit._atomic`).
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from confaudit import _atomic
from confaudit._validate import FloatArray
from confaudit.errors import OutputError
from confaudit.maths.decimate import Decimated
from confaudit.outputs.rrd.entities import (
    ROOT_ESTIMATORS,
    VERDICT_ENTITY,
    Entity,
    band_labels,
    entities,
    log10,
    names,
    plus_minus,
)

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult

APPLICATION_ID = "confaudit"
#: The timeline of the log's own clock.
LOG_TIME = "log_time"
#: Rows per ``send_columns`` call (the size the viewer's chunk store works with).
BLOCK = 1 << 15
#: Values sent at full detail between waits for the SDK to write them out.
_FLUSH_VALUES = 1 << 20


class RrdDetail(StrEnum):
    """How much of every trace the recording keeps (``--rrd-detail``)."""

    LEAN = "lean"
    FULL = "full"


def write_rrd(result: AuditResult, path: str | os.PathLike[str]) -> None:
    """Write the lean recording of ``result`` to ``path`` atomically (module docstring).

    Raises
    ------
    OutputError
        The file cannot be written, or rerun refused the data.
    """
    target = Path(path)
    _atomic.check_writable(target)
    with _recording(target) as rec:
        grid = _Grid(result.log.samples, result.log.sample_time, result.log.t0_ns)
        for e in entities(result):
            d = _series_of(result, e)
            k, values = lean_rows(d)
            _declare(rec, e, e.transform(values[:1]).shape[1])
            _send(rec, grid, e.path, e.transform(values), k)
        _finish(rec, result)


def _same(x: FloatArray) -> FloatArray:
    return x


#: The entity each decimated series feeds at full detail: ``(series) -> (entity name,
#: transform, labels)`` under ``/estimators/NAME/`` (and ``/log/`` for ``y``, ``xc``).
_FULL = {
    "error": ("error", _same, names("xc − x̂c")),
    "error_norm": ("log10_error", log10, lambda m: ["log10 ‖xc − x̂c‖"]),
    "actuator_error": ("actuator_error", _same, names("u − û")),
    "band": ("band", plus_minus, band_labels),
    "band_norm": ("log10_band", log10, lambda m: ["log10 √tr Σc(k)"]),
    "estimate": ("estimate", _same, names("x̂c")),
    "innovation": ("innovation", _same, names("r")),
    "nis": ("nis", _same, lambda m: ["NIS"]),
}


class RrdStream:
    """The ``full`` recording, written while the audit runs, in bounded memory:
    :meth:`tap` takes every block of every series as the analyser computes it (``owner``:
    ``log`` or an estimator), :meth:`begin` starts (again) at each pass over the log, and
    :meth:`finish` adds the verdict and the blueprint and puts the file in place."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.target = Path(path)
        _atomic.check_writable(self.target)
        self._stack: contextlib.ExitStack | None = None
        self.declared: set[str] = set()
        self.pending = 0

    def begin(self, sample_time: float, t0_ns: int = 0) -> None:
        """A pass over the log starts (grid point 0 at ``t0_ns`` on the log's clock): what
        an earlier one wrote is dropped."""
        self.abandon()
        self._stack = contextlib.ExitStack()
        self.rec = self._stack.enter_context(_recording(self.target))
        self.grid = _Grid(0, sample_time, t0_ns)
        self.declared = set()
        self.pending = 0

    def tap(self, owner: str, series: str, values: FloatArray, k0: int) -> None:
        if owner == "log":
            if series not in ("y", "xc"):
                return
            e = Entity(f"/log/{series}", owner, series, _same, names(series))
        else:
            spec = _FULL.get(series)
            if spec is None:
                return
            name, transform, labels = spec
            e = Entity(f"{ROOT_ESTIMATORS}/{owner}/{name}", owner, series, transform, labels)
        v = e.transform(values if values.ndim == 2 else values.reshape(-1, 1))
        if e.path not in self.declared:
            _declare(self.rec, e, v.shape[1])
            self.declared.add(e.path)
        _send(self.rec, self.grid, e.path, v, np.arange(k0, k0 + v.shape[0]))
        self.pending += v.size
        if self.pending >= _FLUSH_VALUES:
            # the SDK encodes and writes on its own threads: wait for it, so that
            # what it holds stays bounded
            flush(self.rec, self.target)
            self.pending = 0

    __call__ = tap

    def finish(self, result: AuditResult) -> None:
        assert self._stack is not None
        try:
            _finish(self.rec, result)
        finally:
            stack, self._stack = self._stack, None
            stack.close()

    def abandon(self) -> None:
        """Stop without a recording (the temporary file is removed)."""
        if self._stack is None:
            return
        stack, self._stack = self._stack, None
        with contextlib.suppress(_Abandon):
            stack.__exit__(_Abandon, _Abandon(), None)


class _Abandon(Exception):
    pass


@contextlib.contextmanager
def _recording(target: Path) -> Iterator[Any]:
    rr = rerun()

    _release()
    with _atomic.atomic_path(target) as tmp:
        # a fresh id: the viewer merges recordings that share one
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        try:
            rec.save(tmp)
            yield rec
            flush(rec, target)
        except (ValueError, TypeError, RuntimeError) as exc:
            raise OutputError(f"{target}: rerun refused the recording ({exc})") from None
        finally:
            # after a failed write the SDK's writer thread is gone: disconnecting only
            # drops the sink (the temporary file is removed by atomic_path)
            with contextlib.suppress(RuntimeError):
                rec.disconnect()  # writes the footer and closes the file
        _fsync(tmp, target)


def _release() -> None:
    """Let the SDK end the threads of the recordings written before (a batcher and a
    sink each: two OS threads and a few MiB per recording, which ``batch --rrd`` would
    otherwise keep for every log).

    The SDK ends a recording's threads only in a sweep over the recordings nothing refers
    to any more (``flush_and_cleanup_orphaned_recordings``), and a reference cycle (a
    traceback, a generator) can hold one until the cycle collector runs: hence the
    collection first. Called as a recording starts, when the previous one is done with.
    """
    import gc

    import rerun_bindings

    gc.collect()
    rerun_bindings.flush_and_cleanup_orphaned_recordings()


def rerun() -> Any:
    """The ``rerun`` module, its Rust log quiet unless ``RUST_LOG`` says otherwise.

    The SDK's Rust side prints its own coloured lines on stderr (a write that failed is
    three of them); the command line says what went wrong in one line of its own. The
    level is read once, when the bindings load: hence here, before the first import.
    """
    os.environ.setdefault("RUST_LOG", "off")
    import rerun as rr

    return rr


def flush(rec: Any, target: Path) -> None:
    """Wait for the SDK's writer thread; its failure (a full disk, a file-size limit: the
    thread stops and ``flush`` raises ``RuntimeError``) is an :class:`OutputError`."""
    try:
        rec.flush()
    except RuntimeError as exc:
        raise OutputError(
            f"cannot write {target}: the recording's writer stopped ({exc})"
        ) from None


def _finish(rec: Any, result: AuditResult) -> None:
    rr = rerun()

    from confaudit.outputs.report.document import verdict_markdown
    from confaudit.outputs.rrd.blueprint import blueprint

    rec.log(
        VERDICT_ENTITY,
        rr.TextDocument(verdict_markdown(result), media_type=rr.MediaType.MARKDOWN),
        static=True,
        strict=True,
    )
    send_blueprint(rec, blueprint(result))


def send_blueprint(rec: Any, bp: Any) -> None:
    """Send the blueprint ``bp`` to ``rec`` (as ``rec.send_blueprint``), its own stream
    ended after.

    The SDK builds a blueprint on a blueprint stream of its own with a memory sink (two
    OS threads, a batcher and a sender) and never ends that stream: ``send_blueprint``
    would leave both threads behind for every recording written (``batch --rrd``: two
    per log). This is what ``rerun.send_blueprint`` does (``create_in_memory_blueprint``,
    then the bindings' ``send_blueprint``) with the stream disconnected once its chunks
    are sent; an SDK without these bindings takes its own path.
    """
    rr = rerun()
    try:
        import rerun_bindings as bindings

        stream = rr.RecordingStream._from_native(
            bindings.new_blueprint(
                application_id=APPLICATION_ID,
                make_default=False,
                make_thread_default=False,
                default_enabled=True,
            )
        )
    except (ImportError, AttributeError, TypeError):
        rec.send_blueprint(bp)
        return
    try:
        stream.set_time("blueprint", sequence=0)
        bp.to_blueprint()._log_to_stream(stream)
        storage = stream.memory_recording()
        bindings.send_blueprint(storage.storage, True, True, recording=rec.to_native())
    finally:
        stream.disconnect()


def _series_of(result: AuditResult, e: Entity) -> Decimated:
    s = result.series
    return s.log[e.series] if e.owner == "log" else s.estimators[e.owner][e.series]


#: The most samples between two logged rows, as a fraction of the log (``lean``).
MAX_GAP = 1e-3


def lean_rows(d: Decimated) -> tuple[Any, FloatArray]:
    """The rows a lean recording logs of ``d``: ``(k, values)`` (see module docstring)."""
    if d.change_k is not None and d.change_rows is not None:
        return held_rows(d.change_k, d.change_rows, d.n)
    if d.width == 1:
        return d.edges[:-1], d.first
    first, stop = d.edges[:-1], d.edges[1:]
    size = stop - first
    full_gap = d.nonfinite == size
    gap = np.full((first.size, d.m), np.nan)
    # bucket b: its minimum at its first sample, its maximum at its last; a bucket with
    # nothing finite is one gap
    k = np.stack([first, stop - 1], axis=1).reshape(-1)
    values = np.stack([np.where(full_gap[:, None], gap, d.lo), d.hi], axis=1).reshape(-1, d.m)
    keep = np.stack([np.ones_like(full_gap), ~full_gap & (size > 1)], axis=1).reshape(-1)
    return k[keep], values[keep]


def held_rows(k: Any, rows: FloatArray, n: int) -> tuple[Any, FloatArray]:
    """The rows ``rows`` at their changes ``k`` (``k[0] = 0``), with the held value added
    every ``floor((n - 1) MAX_GAP)`` samples, so no two logged rows are further apart than
    :data:`MAX_GAP` of the log. The viewer, zoomed out, draws a line through one point per
    pixel column: between two rows far apart it would draw a slope where the series is
    flat (a band that froze at ``k = 24`` as a decay over the whole log)."""
    step = max(1, int((n - 1) * MAX_GAP))
    grid = np.arange(0, n, step, dtype=np.int64)
    if n > 0:
        grid = np.union1d(grid, [n - 1])
    k = np.asarray(k, dtype=np.int64)
    at = np.union1d(k, grid)
    held = np.searchsorted(k, at, side="right") - 1
    return at, np.asarray(rows)[held]


class _Grid:
    """The timelines of the log's grid: ``k``, ``t = k Ts`` and ``log_time``."""

    def __init__(self, n: int, sample_time: float, t0_ns: int) -> None:
        rr = rerun()

        self.rr = rr
        self.n = n
        self.sample_time = sample_time
        self.ts_ns = round(sample_time * 1e9)
        self.t0_ns = int(t0_ns)

    def columns(self, k: Any) -> list[Any]:
        rr = self.rr
        k = np.asarray(k, dtype=np.int64)
        # the log time of grid point k as the log's writer and the audit MCAP place it:
        # t0 + round(k Ts * 1e9), ties to even
        offsets = np.rint(k * self.sample_time * 1e9).astype(np.int64)
        out = [
            rr.TimeColumn("k", sequence=k),
            rr.TimeColumn("t", duration=(k * self.ts_ns).astype("timedelta64[ns]")),
        ]
        # a timestamp timeline is signed 64-bit ns: rows at or past 2^63 ns (a log clock
        # beyond the year 2262) are on k and t only
        if k.size and self.t0_ns + int(offsets[-1]) < 2**63:
            log_ns = np.int64(self.t0_ns) + offsets
            out.append(rr.TimeColumn(LOG_TIME, timestamp=log_ns.astype("datetime64[ns]")))
        return out


def finite_rows(values: FloatArray) -> Any:
    """Rows whose entries are all finite."""
    ok = np.ones(values.shape[0], dtype=bool)
    for j in range(values.shape[1]):
        ok &= np.isfinite(values[:, j])
    return ok


def _declare(rec: Any, e: Entity, m: int) -> None:
    """Static series names and colours of an entity."""
    rr = rerun()

    rec.log(
        e.path,
        rr.SeriesLines(names=e.labels(m), colors=[_colour(j, m, e.path) for j in range(m)]),
        static=True,
        strict=True,
    )


def _send(rec: Any, grid: _Grid, entity: str, values: FloatArray, k: Any) -> None:
    """``values`` at the samples ``k``, in blocks of :data:`BLOCK` rows; non-finite rows as
    empty batches."""
    rr = grid.rr
    m = values.shape[1]
    finite_all = finite_rows(values)
    for start in range(0, values.shape[0], BLOCK):
        part = slice(start, start + BLOCK)
        block = values[part]
        finite = finite_all[part]
        if finite.all():
            column = rr.Scalars.columns(scalars=block)  # one batch of m per row
        else:  # gaps: empty batches, which the viewer draws as breaks
            flat = np.ascontiguousarray(block[finite]).reshape(-1)
            column = rr.Scalars.columns(scalars=flat).partition(
                np.where(finite, m, 0).astype(np.int32)
            )
        rec.send_columns(entity, grid.columns(np.asarray(k)[part]), column, strict=True)


#: matplotlib's tab10, so the viewer and the report agree on component colours.
_TAB10 = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)


def _colour(j: int, m: int, entity: str) -> tuple[int, int, int, int]:
    if entity.endswith("/band"):
        r, g, b = _TAB10[(j % (m // 2)) % 10]
        return (r, g, b, 110)  # the band in its component's colour, faded
    if entity.endswith(("/log10_error", "/nis")):
        return (*_TAB10[0], 255)
    if entity.endswith("/log10_band"):
        return (40, 40, 40, 200)
    if entity == "/log/xc":
        return (*_TAB10[j % 10], 150)  # behind the estimates in the same view
    return (*_TAB10[j % 10], 255)


def _fsync(tmp: Path, target: Path) -> None:
    try:
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    except OSError as exc:
        raise OutputError(f"{target}: cannot write ({exc.strerror or exc})") from None
