"""Array helpers shared by the outputs (report plots and the ``.rrd``): no I/O, no plotting.

* :func:`row_norm` -- ``||e(k)||`` per sample without overflow (a diverged estimate's
  error reaches 1e308 before it becomes infinite);
* :func:`state_scale` -- the size of the logged controller state, the yardstick of the
  relative errors, and :data:`ROUNDING` of it, the level a perfect reconstruction in
  double precision ends at;
* :func:`envelope` -- min/max decimation per bin, so that a 10^6-sample trace is drawn
  as a few thousand points without hiding its spikes.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray

IntArray = npt.NDArray[np.int64]
#: Double-precision rounding, relative: an error at ``ROUNDING * scale`` is exact.
ROUNDING = float(np.finfo(np.float64).eps)


def row_norm(a: FloatArray) -> FloatArray:
    """Euclidean norm of each row; NaN where any entry is NaN, inf where any is infinite."""
    if a.shape[1] == 0:
        return np.zeros(a.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.sqrt(np.einsum("ij,ij->i", a, a))
        # squares overflow past 1e154: those rows (a diverging estimate) by hypot, which
        # does not; hypot(inf, nan) is inf by IEEE 754, and a row with a NaN is unknown
        big = np.isinf(out)
        if np.any(big):
            out[big] = np.hypot.reduce(a[big], axis=1)
    out[np.isnan(a).any(axis=1)] = np.nan
    return np.asarray(out, dtype=np.float64)


def state_scale(xc: FloatArray | None, prior_trace: float | None) -> float:
    """``sqrt(mean ||xc||^2)`` over the logged samples, else ``sqrt(tr Sigma0_c)``, else 1."""
    if xc is not None:
        ok = np.isfinite(xc).all(axis=1)
        if np.any(ok):
            rms = float(np.sqrt(np.mean(np.sum(xc[ok] ** 2, axis=1))))
            if rms > 0:
                return rms
    if prior_trace is not None and prior_trace > 0:
        return float(np.sqrt(prior_trace))
    return 1.0


def linear_edges(start: int, stop: int, bins: int) -> IntArray:
    """Bin edges over ``[start, stop)``: every sample its own bin when there are few."""
    if stop - start <= bins:
        return np.arange(start, stop + 1, dtype=np.int64)
    return np.unique(np.linspace(start, stop, bins + 1).round().astype(np.int64))


def log_edges(stop: int, bins: int, linear_head: int = 20) -> IntArray:
    """Bin edges over ``[0, stop)``, one per sample for the first ``linear_head``, then
    uniform in ``log k`` (for plots whose time axis is logarithmic)."""
    if stop <= linear_head + bins:
        return np.arange(0, stop + 1, dtype=np.int64)
    head = np.arange(0, linear_head, dtype=np.int64)
    tail = np.geomspace(linear_head, stop, bins).round().astype(np.int64)
    return np.unique(np.concatenate([head, tail, [stop]]))


def envelope(y: FloatArray, edges: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per bin ``[edges[i], edges[i+1])`` of the 1-D ``y``: its centre, min and max.

    NaN samples are ignored; a bin of NaN only is NaN (a gap stays a gap).
    """
    lo_idx = edges[:-1]
    seg = y[edges[0] : edges[-1]]
    offsets = lo_idx - edges[0]
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(seg, offsets)
        hi = np.fmax.reduceat(seg, offsets)
    centre = 0.5 * (lo_idx + edges[1:] - 1).astype(np.float64)
    return centre, np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def extreme_rows(y: FloatArray, max_rows: int) -> IntArray:
    """Indices of the samples that keep the look of the 1-D ``y`` in about ``max_rows``
    points: per bin its smallest and largest finite value and its first non-finite one
    (so that a gap stays a gap). All indices when ``y`` is short."""
    n = y.size
    if n <= max_rows:
        return np.arange(n, dtype=np.int64)
    width = int(np.ceil(2 * n / max_rows))
    bins = -(-n // width)
    pad = np.full(bins * width, np.nan)
    pad[:n] = y
    grid = pad.reshape(bins, width)
    bad = ~np.isfinite(grid)
    bad[-1, n - (bins - 1) * width :] = False  # the padding is not a gap
    lo = np.argmin(np.where(bad | np.isnan(grid), np.inf, grid), axis=1)
    hi = np.argmax(np.where(bad | np.isnan(grid), -np.inf, grid), axis=1)
    first_bad = np.argmax(bad, axis=1)
    base = np.arange(bins, dtype=np.int64) * width
    picks = [base + lo, base + hi, (base + first_bad)[bad.any(axis=1)], np.array([0, n - 1])]
    out = np.unique(np.concatenate(picks).astype(np.int64))
    return out[out < n]
