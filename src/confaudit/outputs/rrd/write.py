"""A Rerun ``.rrd`` recording of an audit: the traces, to scroll through in ``rerun OUT.rrd``.

Written with an explicit :class:`rerun.RecordingStream` (no global recording, no
viewer), in bulk: ``send_columns`` with whole blocks of :data:`BLOCK` samples per call
(one call per entity for logs up to 32768 samples, 31 for 10^6; never one per sample),
on two timelines: ``k`` (sequence: the sample index) and ``t`` (duration since the log's
start, ``k * Ts``). Entities (:data:`ROOT_ESTIMATORS` per estimator)::

    /verdict                           static Markdown: the report's text, no plots
    /log/y, /log/xc                    the measurements and the logged controller state
    /estimators/NAME/error             xc - xc^ per component
    /estimators/NAME/band              +-sqrt(diag Sc(k)) per component (kalman, observer)
    /estimators/NAME/estimate          xc^
    /estimators/NAME/log10_error       log10 ||xc - xc^|| (exact zeros at ZERO_LOG10) *
    /estimators/NAME/log10_band        log10 sqrt(tr Sc(k)) *
    /estimators/NAME/innovation, /nis  the predictor's innovation and its NIS
    /estimators/NAME/actuator_error    u - u^, only when the log has no xc

Missing and infinite values. A sample where any component of an entity is NaN (a gap)
or infinite (a diverged estimate) is logged as an *empty* batch, which the viewer
draws as a break in the lines; nothing non-finite is written. Runs of identical rows
are thinned to their first and last row (bitwise equal, so the value at every ``k`` is
still the latest one logged at or before it); this keeps a band that froze after the
gain converged, an estimate that stopped at its overflow, or an exactly-zero error from
costing a row per sample. The entities marked * exist for display only (the viewer has
no log axis): beyond :data:`DISPLAY_ROWS` samples they keep each bin's extremes (and its
gaps) at their own ``k``; every other entity holds the audit's arrays exactly.

The file is written under a temporary name beside the target, the stream flushed and
disconnected (the footer written), then renamed (:mod:`confaudit._atomic`).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from confaudit import _atomic
from confaudit._validate import FloatArray
from confaudit.errors import OutputError
from confaudit.outputs._labels import component_labels
from confaudit.outputs._series import extreme_rows
from confaudit.outputs.rrd.entities import (
    DISPLAY_ONLY,
    ROOT_ESTIMATORS,
    VERDICT_ENTITY,
    entity_names,
    entity_values,
)

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult

APPLICATION_ID = "confaudit"
#: Rows per ``send_columns`` call. One call per trace would make rerun encode a single
#: ~40 MB chunk per entity for 10^6 samples, whose freshly mapped buffers cost more
#: (page faults) than the encoding: 2^15-row blocks write 8 x 10^6 rows in 1.1-1.4 s
#: instead of 3.6 s here, and are the size the viewer's chunk store works with.
BLOCK = 1 << 15
#: Rows kept at most of an entity derived for display only (:data:`DISPLAY_ONLY`): each
#: bin's smallest and largest value (and its gaps) at their own k.
DISPLAY_ROWS = 1 << 15


def write_rrd(result: AuditResult, path: str | os.PathLike[str]) -> None:
    """Write the recording of ``result`` to ``path`` atomically.

    Raises
    ------
    OutputError
        The file cannot be written, or rerun refused the data.
    """
    import rerun as rr

    from confaudit.outputs.report.document import verdict_markdown
    from confaudit.outputs.rrd.blueprint import blueprint

    target = Path(path)
    _atomic.check_writable(target)
    bp = blueprint(result)
    text = verdict_markdown(result)
    with _atomic.atomic_path(target) as tmp:
        # a fresh id: the viewer merges recordings that share one
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        try:
            rec.save(tmp, default_blueprint=bp)
            _log(rec, result, text)
        except (ValueError, TypeError, RuntimeError) as exc:
            raise OutputError(f"{target}: rerun refused the recording ({exc})") from None
        finally:
            rec.flush()
            rec.disconnect()  # writes the footer and closes the file
        _fsync(tmp, target)


def kept_rows(values: FloatArray, finite: Any = None) -> Any:
    """Rows to log: all but the interior of runs of identical rows.

    Rows compare bitwise (``-0.0`` differs from ``0.0``); a row with a non-finite entry is
    a gap, and all gaps are alike. ``finite`` may pass :func:`finite_rows` of ``values``.
    """
    n = values.shape[0]
    keep = np.ones(n, dtype=bool)
    if n <= 2:
        return keep
    finite = finite_rows(values) if finite is None else finite
    bits = values.view(np.int64)  # same item size: a view whatever the strides
    same_bits = np.ones(n - 1, dtype=bool)
    for j in range(values.shape[1]):  # column by column: all(axis=1) over 3 columns is slow
        same_bits &= bits[1:, j] == bits[:-1, j]
    same = np.where(finite[1:] & finite[:-1], same_bits, ~finite[1:] & ~finite[:-1])
    keep[1:-1] = ~(same[:-1] & same[1:])
    return keep


def finite_rows(values: FloatArray) -> Any:
    """Rows whose entries are all finite."""
    ok = np.ones(values.shape[0], dtype=bool)
    for j in range(values.shape[1]):
        ok &= np.isfinite(values[:, j])
    return ok


# --- logging --------------------------------------------------------------------------


def _log(rec: Any, result: AuditResult, text: str) -> None:
    import rerun as rr

    log = result.log
    rec.log(
        VERDICT_ENTITY,
        rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
        static=True,
        strict=True,
    )
    grid = _Grid(rr, log.samples, log.sample_time)
    y_names = component_labels(log, "measurement") or _names("y", log.y.shape[1])
    _series(rec, grid, "/log/y", np.asarray(log.y), y_names)
    if log.xc is not None:
        _series(rec, grid, "/log/xc", np.asarray(log.xc), _names("xc", log.xc.shape[1]))
    for name, f in result.estimators.items():
        root = f"{ROOT_ESTIMATORS}/{name}"
        for entity in entity_names(f):
            path = f"{root}/{entity}"
            if entity == "band" and f.band is not None:
                # +-sigma thin like sigma: build the 2m columns for the kept rows only
                sigma = np.asarray(f.band, dtype=np.float64)
                index = np.flatnonzero(kept_rows(sigma))
                rows = sigma[index]
                _send(
                    rec,
                    grid,
                    path,
                    np.hstack([rows, -rows]),
                    index,
                    _labels(entity, 2 * rows.shape[1]),
                )
                continue
            values = entity_values(f, entity)
            limit = DISPLAY_ROWS if entity in DISPLAY_ONLY else None
            _series(rec, grid, path, values, _labels(entity, values.shape[1]), limit)


class _Grid:
    """The two timelines of the log's grid: ``k`` and ``t = k Ts``, in blocks.

    Entities logged at every sample share the time columns of each block.
    """

    def __init__(self, rr: Any, n: int, sample_time: float) -> None:
        self.rr = rr
        self.n = n
        self.k = np.arange(n, dtype=np.int64)
        self.t = (self.k * round(sample_time * 1e9)).astype("timedelta64[ns]")
        self._blocks: dict[int, list[Any]] = {}

    def columns(self, rows: Any) -> list[Any]:
        """Time columns of ``rows``: a block slice (cached) or an index array."""
        if isinstance(rows, slice):
            cached = self._blocks.get(rows.start)
            if cached is None:
                cached = self._blocks[rows.start] = self._make(rows)
            return cached
        return self._make(rows)

    def _make(self, rows: Any) -> list[Any]:
        rr = self.rr
        return [
            rr.TimeColumn("k", sequence=self.k[rows]),
            rr.TimeColumn("t", duration=self.t[rows]),
        ]


def _series(
    rec: Any,
    grid: _Grid,
    entity: str,
    values: FloatArray,
    names: list[str],
    max_rows: int | None = None,
) -> None:
    """Thin ``values`` (identical runs; with ``max_rows``, to each bin's extremes for a
    display-only trace) and send the rest."""
    finite = finite_rows(values)
    keep = kept_rows(values, finite)
    index = None if keep.all() else np.flatnonzero(keep)
    if max_rows is not None and values.shape[0] > max_rows:
        index = np.flatnonzero(keep) if index is None else index
        index = index[extreme_rows(values[index, 0], max_rows)]
    if index is None:
        _send(rec, grid, entity, values, None, names, finite)
    else:
        _send(rec, grid, entity, values[index], index, names, finite[index])


def _send(
    rec: Any,
    grid: _Grid,
    entity: str,
    values: FloatArray,
    index: Any,
    names: list[str],
    finite: Any = None,
) -> None:
    """Static series names and colours, then ``values`` (every sample when ``index`` is
    None, else the samples ``index``; ``finite`` their :func:`finite_rows`) in blocks of
    :data:`BLOCK` rows."""
    finite_all = finite_rows(values) if finite is None else finite
    rr = grid.rr
    m = values.shape[1]
    rec.log(
        entity,
        rr.SeriesLines(names=names, colors=[_colour(j, m, entity) for j in range(m)]),
        static=True,
        strict=True,
    )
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
        times = grid.columns(part if index is None else index[part])
        rec.send_columns(entity, times, column, strict=True)


def _labels(entity: str, m: int) -> list[str]:
    if entity == "band":
        half = m // 2
        return [f"+σ{j + 1}" for j in range(half)] + [f"−σ{j + 1}" for j in range(half)]
    labels = {
        "error": "xc − x̂c",
        "estimate": "x̂c",
        "actuator_error": "u − û",
        "innovation": "r",
    }
    if entity in labels:
        return _names(labels[entity], m)
    return {
        "log10_error": ["log10 ‖xc − x̂c‖"],
        "log10_band": ["log10 √tr Σc(k)"],
        "nis": ["NIS"],
    }.get(entity, _names(entity, m))


def _names(prefix: str, m: int) -> list[str]:
    return [prefix] if m == 1 else [f"{prefix}[{j + 1}]" for j in range(m)]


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
