"""The audit's statistics (:mod:`confaudit.maths.findings`), accumulated block by block.

Each accumulator takes the rows of a log in order, in blocks of any size, and gives at
the end exactly what the whole-log formula gives: sums are exact
(:mod:`confaudit._exactsum`, rounded once), everything per row is computed by the
numba kernels below in a fixed order, and what depends on the future (the observed
leak time, whose threshold may be known only at the end) keeps the few rows that can
still matter. Nothing here grows with the log but that leak-time stack, which holds the
samples whose error exceeds every later one (a few per decade of samples in practice).

* :class:`TailSummary` -- ``final_error_rms`` and its relative value over the tail
  ``[tail_start, n)`` (:class:`ErrorSummary`, :func:`confaudit.maths.findings.error_summary`);
* :class:`LeakTime` -- the first ``k`` from which ``||e||^2 <= threshold`` holds to the end;
* :class:`MeanOf` -- the mean of the finite values (NIS) and their exact sum;
* :class:`ControllerResidual` -- the controller equation on the logged ``xc``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from confaudit import _exactsum as es
from confaudit._exactsum import F64Array, I64Array
from confaudit._jit import kernel


@dataclass(frozen=True)
class ErrorSummary:
    """``final_error_rms = sqrt(mean ||xc - xc^||^2)`` over the last 10 % of samples
    (those with a logged ``xc``) and that divided by ``sqrt(mean ||xc||^2)`` there."""

    final_error_rms: float | None
    relative_final_error: float | None
    tail_samples: int


@kernel()
def row_squares(a: F64Array, out: F64Array) -> None:  # pragma: no cover - compiled
    """``out[k] = a[k, 0]**2 + a[k, 1]**2 + ...`` in that order (overflow gives inf)."""
    for k in range(a.shape[0]):
        acc = 0.0
        for j in range(a.shape[1]):
            acc += a[k, j] * a[k, j]
        out[k] = acc


@kernel()
def _tail(
    e: F64Array, x: F64Array, k0: int, tail_start: int, acc_e: I64Array, acc_x: I64Array
) -> int:  # pragma: no cover - compiled
    """Rows of the tail with a known error (no NaN) and a finite reference into the sums."""
    n = 0
    m = e.shape[1]
    for r in range(max(0, tail_start - k0), e.shape[0]):
        ok = True
        for j in range(m):
            if np.isnan(e[r, j]) or not np.isfinite(x[r, j]):
                ok = False
        if not ok:
            continue
        se = 0.0
        sx = 0.0
        for j in range(m):
            se += e[r, j] * e[r, j]
            sx += x[r, j] * x[r, j]
        es.add(acc_e, se)
        es.add(acc_x, sx)
        n += 1
    return n


@_tail.twin
def _tail_twin(
    e: F64Array, x: F64Array, k0: int, tail_start: int, acc_e: I64Array, acc_x: I64Array
) -> int:
    """:func:`_tail` on whole arrays."""
    ee, xx = e[max(0, tail_start - k0) :], x[max(0, tail_start - k0) :]
    ok = ~(np.isnan(ee) | ~np.isfinite(xx)).any(axis=1)
    es.add_array(acc_e, _squares(ee)[ok])
    es.add_array(acc_x, _squares(xx)[ok])
    return int(np.count_nonzero(ok))


def _squares(a: F64Array) -> F64Array:
    """``a[k, 0]**2 + a[k, 1]**2 + ...`` per row, from ``0.0`` in that order (the
    kernels' loop, one column at a time over all rows: the same roundings)."""
    s = np.zeros(a.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(a.shape[1]):
            s = s + a[:, j] * a[:, j]
    return s


@row_squares.twin
def _row_squares_twin(a: F64Array, out: F64Array) -> None:
    out[:] = _squares(a)


class TailSummary:
    """``sqrt(mean ||e||^2)`` and ``/ sqrt(mean ||x||^2)`` over the rows ``[tail_start, n)``
    where ``e`` is known and ``x`` finite (an infinite error counts, as infinity)."""

    def __init__(self, tail_start: int) -> None:
        self.tail_start = tail_start
        self.acc_e, self.acc_x = es.new_sum(), es.new_sum()
        self.count = 0

    def add(self, e: F64Array, x: F64Array, k0: int) -> None:
        if k0 + e.shape[0] > self.tail_start:
            self.count += _tail(e, x, k0, self.tail_start, self.acc_e, self.acc_x)

    def result(self) -> ErrorSummary:
        if self.count == 0:
            return ErrorSummary(None, None, 0)
        rms = float(np.sqrt(es.value(self.acc_e) / self.count))
        ref = float(np.sqrt(es.value(self.acc_x) / self.count))
        return ErrorSummary(rms, rms / ref if ref > 0 else None, self.count)


@kernel()
def _leak_known(sq: F64Array, k0: int, threshold: float, state: I64Array) -> None:
    """``state``: first known row, last row above the threshold, first known row after it."""
    for r in range(sq.shape[0]):
        v = sq[r]
        if np.isnan(v):
            continue
        k = k0 + r
        if state[0] < 0:
            state[0] = k
        if v > threshold:
            state[1] = k
            state[2] = -1
        elif state[1] >= 0 and state[2] < 0:
            state[2] = k


@_leak_known.twin
def _leak_known_twin(sq: F64Array, k0: int, threshold: float, state: I64Array) -> None:
    """:func:`_leak_known` on whole arrays: the last row above the threshold decides."""
    known = np.flatnonzero(~np.isnan(sq))
    if not known.shape[0]:
        return
    if state[0] < 0:
        state[0] = k0 + known[0]
    above = known[sq[known] > threshold]
    if above.shape[0]:
        state[1] = k0 + above[-1]
        after = known[known > above[-1]]
        state[2] = k0 + after[0] if after.shape[0] else -1
    elif state[1] >= 0 and state[2] < 0:
        state[2] = k0 + known[0]


@kernel()
def _leak_stack(
    sq: F64Array,
    k0: int,
    start: int,
    stack_k: I64Array,
    stack_v: F64Array,
    stack_next: I64Array,
    state: I64Array,
) -> int:  # pragma: no cover - compiled
    """The rows whose value exceeds every later known one, each with the next known row
    after it; ``state``: first known row, stack height. Returns the row it stopped at
    (``sq.shape[0]``: done; less: the stack is full)."""
    h = state[1]
    cap = stack_k.shape[0]
    for r in range(start, sq.shape[0]):
        v = sq[r]
        if np.isnan(v):
            continue
        k = k0 + r
        if state[0] < 0:
            state[0] = k
        if h > 0 and stack_next[h - 1] < 0:
            stack_next[h - 1] = k
        while h > 0 and stack_v[h - 1] <= v:
            h -= 1
        if h >= cap:
            state[1] = h
            return r
        stack_k[h] = k
        stack_v[h] = v
        stack_next[h] = -1
        h += 1
    state[1] = h
    return int(sq.shape[0])


class LeakTime:
    """First ``k`` from which ``||e(k)||^2 <= threshold`` for every later known ``k``
    (:func:`confaudit.audit.core` ``_observed_leak_time``); the threshold may be given
    now or only to :meth:`result`."""

    def __init__(self, threshold: float | None) -> None:
        self.threshold = threshold
        self.state = np.array([-1, -1, -1], np.int64) if threshold is not None else None
        self.stack_state = np.array([-1, 0], np.int64)
        self.stack_k = np.zeros(64, np.int64)
        self.stack_v = np.zeros(64)
        self.stack_next = np.zeros(64, np.int64)

    def add(self, sq: F64Array, k0: int) -> None:
        """``sq``: ``||e(k)||^2`` of the rows ``k0 ..`` (NaN: unknown)."""
        if self.state is not None and self.threshold is not None:
            _leak_known(sq, k0, self.threshold, self.state)
            return
        r = 0
        while True:
            r = _leak_stack(
                sq, k0, r, self.stack_k, self.stack_v, self.stack_next, self.stack_state
            )
            if r >= sq.shape[0]:
                return
            size = 2 * self.stack_k.shape[0]
            self.stack_k = np.resize(self.stack_k, size)
            self.stack_v = np.resize(self.stack_v, size)
            self.stack_next = np.resize(self.stack_next, size)

    def result(self, threshold: float | None = None) -> int | None:
        if self.state is not None:
            first, last, after = (int(v) for v in self.state)
        else:
            assert threshold is not None
            first = int(self.stack_state[0])
            h = int(self.stack_state[1])
            above = np.flatnonzero(self.stack_v[:h] > threshold)
            last = int(self.stack_k[above[-1]]) if above.size else -1
            after = int(self.stack_next[above[-1]]) if above.size else -1
        if first < 0:
            return None
        if last < 0:
            return first
        return after if after >= 0 else None


@kernel()
def _finite_sum(v: F64Array, acc: I64Array) -> int:  # pragma: no cover - compiled
    n = 0
    for x in v:
        if np.isfinite(x):
            es.add(acc, x)
            n += 1
    return n


@_finite_sum.twin
def _finite_sum_twin(v: F64Array, acc: I64Array) -> int:
    finite = v[np.isfinite(v)]
    es.add_array(acc, finite)
    return int(finite.shape[0])


class MeanOf:
    """The exact sum and the mean of the finite values seen (NaN and inf skipped)."""

    def __init__(self) -> None:
        self.acc = es.new_sum()
        self.count = 0

    def add(self, v: F64Array) -> None:
        self.count += _finite_sum(np.ascontiguousarray(v, dtype=np.float64), self.acc)

    @property
    def total(self) -> float:
        return es.value(self.acc)

    def mean(self) -> float | None:
        return self.total / self.count if self.count else None


@kernel()
def _finite_rows_squares(x: F64Array, acc: I64Array) -> int:  # pragma: no cover - compiled
    n = 0
    for k in range(x.shape[0]):
        ok = True
        s = 0.0
        for j in range(x.shape[1]):
            if not np.isfinite(x[k, j]):
                ok = False
            s += x[k, j] * x[k, j]
        if ok:
            es.add(acc, s)
            n += 1
    return n


@_finite_rows_squares.twin
def _finite_rows_squares_twin(x: F64Array, acc: I64Array) -> int:
    ok = np.isfinite(x).all(axis=1)
    es.add_array(acc, _squares(x)[ok])
    return int(np.count_nonzero(ok))


class MeanSquare:
    """``mean ||x(k)||^2`` over the rows whose entries are all finite."""

    def __init__(self) -> None:
        self.acc = es.new_sum()
        self.count = 0

    def add(self, x: F64Array) -> None:
        self.count += _finite_rows_squares(np.ascontiguousarray(x, dtype=np.float64), self.acc)

    def mean(self) -> float | None:
        return es.value(self.acc) / self.count if self.count else None


@kernel()
def _controller(
    A: F64Array,
    B: F64Array,
    y0: F64Array,
    y: F64Array,
    xc: F64Array,
    prev_y: F64Array,
    prev_xc: F64Array,
    have_prev: I64Array,
    acc_res: I64Array,
    acc_act: I64Array,
) -> int:  # pragma: no cover - compiled
    """Rows ``xc(k+1)`` against ``A xc(k) + B (y(k) - y0)`` (previous row carried over)."""
    n_c = A.shape[0]
    n = 0
    pred = np.empty(n_c)
    for r in range(y.shape[0]):
        if have_prev[0]:
            ok = True
            for i in range(n_c):
                acc = 0.0
                for j in range(n_c):
                    acc += A[i, j] * prev_xc[j]
                for j in range(B.shape[1]):
                    acc += B[i, j] * (prev_y[j] - y0[j])
                pred[i] = acc
                if not (np.isfinite(acc) and np.isfinite(xc[r, i])):
                    ok = False
            if ok:
                sr = 0.0
                sa = 0.0
                for i in range(n_c):
                    d = pred[i] - xc[r, i]
                    sr += d * d
                    sa += xc[r, i] * xc[r, i]
                es.add(acc_res, sr)
                es.add(acc_act, sa)
                n += 1
        for j in range(y.shape[1]):
            prev_y[j] = y[r, j]
        for i in range(n_c):
            prev_xc[i] = xc[r, i]
        have_prev[0] = 1
    return n


class ControllerResidual:
    """``||A xc(k) + B (y(k) - y0) - xc(k+1)|| / ||xc(k+1)||`` over the rows where both
    sides are finite (:func:`confaudit.maths.findings.controller_equation_consistency`)."""

    def __init__(self, A: F64Array, B: F64Array, y0: F64Array) -> None:
        self.A, self.B, self.y0 = (np.ascontiguousarray(a, dtype=np.float64) for a in (A, B, y0))
        self.prev_y = np.zeros(self.B.shape[1])
        self.prev_xc = np.zeros(self.A.shape[0])
        self.have_prev = np.zeros(1, np.int64)
        self.acc_res, self.acc_act = es.new_sum(), es.new_sum()
        self.count = 0

    def add(self, y: F64Array, xc: F64Array) -> None:
        self.count += _controller(
            self.A,
            self.B,
            self.y0,
            np.ascontiguousarray(y, dtype=np.float64),
            np.ascontiguousarray(xc, dtype=np.float64),
            self.prev_y,
            self.prev_xc,
            self.have_prev,
            self.acc_res,
            self.acc_act,
        )

    def result(self) -> tuple[float, int] | None:
        """``(relative residual, rows)``, or ``None`` without a usable row."""
        if self.count == 0:
            return None
        scale = float(np.sqrt(es.value(self.acc_act)))
        res = float(np.sqrt(es.value(self.acc_res))) / scale if scale > 0 else 0.0
        return res, self.count


@kernel()
def actuator_rows(
    C: F64Array,
    D: F64Array,
    y0: F64Array,
    y: F64Array,
    u: F64Array,
    xc_hat: F64Array,
    out: F64Array,
) -> None:  # pragma: no cover - compiled
    """``out = u - (C xc^ + D (y - y0))`` per row, sums in index order (NaN/inf propagate)."""
    for k in range(u.shape[0]):
        for i in range(u.shape[1]):
            acc = 0.0
            for j in range(C.shape[1]):
                acc += C[i, j] * xc_hat[k, j]
            for j in range(D.shape[1]):
                acc += D[i, j] * (y[k, j] - y0[j])
            out[k, i] = u[k, i] - acc


@kernel()
def _row_norm(a: F64Array, k: int, s: float) -> float:  # pragma: no cover - compiled
    """``||a[k]||`` given its sum of squares ``s``: NaN with a NaN entry, by ``hypot``
    where the squares overflow (a diverging estimate reaches 1e308 before inf)."""
    for j in range(a.shape[1]):
        if np.isnan(a[k, j]):
            return np.nan
    if s - s == 0.0:
        return float(np.sqrt(s))
    h = 0.0
    for j in range(a.shape[1]):
        h = np.hypot(h, a[k, j])
    return h


@kernel()
def error_rows(
    xc: F64Array, xc_hat: F64Array, inf_from: int, e: F64Array, sq: F64Array, norm: F64Array
) -> None:  # pragma: no cover - compiled
    """``e = xc - xc^`` (``xc^`` infinite from row ``inf_from`` on: a diverged estimate's
    error is infinite, not unknown), ``sq = ||e||^2`` in index order and ``norm = ||e||``."""
    for k in range(xc.shape[0]):
        s = 0.0
        for j in range(xc.shape[1]):
            h = np.inf if k >= inf_from else xc_hat[k, j]
            d = xc[k, j] - h
            e[k, j] = d
            s += d * d
        sq[k] = s
        norm[k] = _row_norm(e, k, s)


@kernel()
def norm_rows(a: F64Array, norm: F64Array) -> None:  # pragma: no cover - compiled
    """``norm = ||a(k)||`` per row (as :func:`error_rows`)."""
    for k in range(a.shape[0]):
        s = 0.0
        for j in range(a.shape[1]):
            s += a[k, j] * a[k, j]
        norm[k] = _row_norm(a, k, s)


@kernel()
def band_rows(diag: F64Array, band: F64Array, norm: F64Array) -> None:  # pragma: no cover
    """``band = sqrt(max(diag Sc, 0))`` (NaN stays NaN) and its row norm ``sqrt(tr)``."""
    for k in range(diag.shape[0]):
        s = 0.0
        for j in range(diag.shape[1]):
            d = diag[k, j]
            b = np.sqrt(d) if d > 0.0 else (0.0 if d <= 0.0 else d)
            band[k, j] = b
            s += b * b
        norm[k] = _row_norm(band, k, s)


@kernel()
def first_nonfinite_row(a: F64Array) -> int:  # pragma: no cover - compiled
    """The first row of ``a`` with a non-finite entry (``-1``: none)."""
    for k in range(a.shape[0]):
        for j in range(a.shape[1]):
            v = a[k, j]
            if v - v != 0.0:
                return k
    return -1


def _norms(a: F64Array, s: F64Array) -> F64Array:
    """:func:`_row_norm` of every row of ``a`` given the sums of squares ``s``."""
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.sqrt(s)
        wide = np.flatnonzero(s - s != 0.0)
        if wide.shape[0]:
            h = np.zeros(wide.shape[0])
            for j in range(a.shape[1]):
                h = np.hypot(h, a[wide, j])
            norm[wide] = h
    norm[np.isnan(a).any(axis=1)] = np.nan
    return norm


@error_rows.twin
def _error_rows_twin(
    xc: F64Array, xc_hat: F64Array, inf_from: int, e: F64Array, sq: F64Array, norm: F64Array
) -> None:
    h = np.where((np.arange(xc.shape[0]) >= inf_from)[:, None], np.inf, xc_hat)
    with np.errstate(invalid="ignore"):
        e[:] = xc - h
    sq[:] = s = _squares(e)
    norm[:] = _norms(e, s)


@norm_rows.twin
def _norm_rows_twin(a: F64Array, norm: F64Array) -> None:
    norm[:] = _norms(a, _squares(a))


@band_rows.twin
def _band_rows_twin(diag: F64Array, band: F64Array, norm: F64Array) -> None:
    with np.errstate(invalid="ignore"):
        b = np.where(diag > 0.0, np.sqrt(diag), np.where(diag <= 0.0, 0.0, diag))
    band[:] = b
    norm[:] = _norms(band, _squares(band))


@first_nonfinite_row.twin
def _first_nonfinite_row_twin(a: F64Array) -> int:
    with np.errstate(invalid="ignore"):
        rows = np.flatnonzero(((a - a) != 0.0).any(axis=1))
    return int(rows[0]) if rows.shape[0] else -1


class TailFit:
    """Per channel ``j``, the normalised-RMSE fit ``100 (1 - ||e_j|| / ||x_j - mean x_j||)``
    (in %, as :mod:`confaudit.maths.simfit`, MATLAB's ``compare``) over the rows
    ``[tail_start, n)`` where ``e`` is known and ``x`` finite (:class:`TailSummary`'s rows),
    from exact sums of ``e_j^2``, ``x_j`` and ``x_j^2``; NaN for a channel without
    variation there (or no row), ``-inf`` where the error is infinite."""

    def __init__(self, tail_start: int, width: int) -> None:
        self.tail_start = tail_start
        self.sums = [[es.new_sum() for _ in range(3)] for _ in range(width)]
        self.count = 0

    def add(self, e: F64Array, x: F64Array, k0: int) -> None:
        lo = max(0, self.tail_start - k0)
        if lo >= e.shape[0]:
            return
        ee, xx = e[lo:], x[lo:]
        ok = ~np.isnan(ee).any(axis=1) & np.isfinite(xx).all(axis=1)
        ee, xx = ee[ok], xx[ok]
        self.count += int(ee.shape[0])
        for j, (se, sx, sxx) in enumerate(self.sums):
            # squares beyond a float are infinite sums, read as such by result()
            with np.errstate(over="ignore"):
                es.add_array(se, np.ascontiguousarray(ee[:, j] * ee[:, j]))
                es.add_array(sx, np.ascontiguousarray(xx[:, j]))
                es.add_array(sxx, np.ascontiguousarray(xx[:, j] * xx[:, j]))

    def result(self) -> F64Array:
        out = np.full(len(self.sums), np.nan)
        n = self.count
        if n == 0:
            return out
        for j, (se, sx, sxx) in enumerate(self.sums):
            mean = es.value(sx) / n
            with np.errstate(over="ignore", invalid="ignore"):
                spread = es.value(sxx) - n * mean * mean
            err = es.value(se)
            # constant, or a spread beyond a float: nothing to fit
            if not (np.isfinite(spread) and spread > 1e-12 * es.value(sxx)):
                continue
            out[j] = -np.inf if not np.isfinite(err) else 100.0 * (1.0 - np.sqrt(err / spread))
        return out


#: An error this many times the largest size of the signal so far is a divergence.
GROWTH_FACTOR = 1e6


class Growth:
    """The first row where an error outgrows its signal: ``||e(k)|| > GROWTH_FACTOR *
    max_{j <= k} ||x(j)||`` (NaN rows skipped), fed in blocks with the same answer for
    any cut of the rows.

    An unstable ``Ac`` (or a wrong model) amplifies the estimate's error geometrically;
    long before it overflows, an error six orders of magnitude beyond everything the
    logged signal has been is no estimate: from that row on it counts as diverged.
    """

    def __init__(self, factor: float = GROWTH_FACTOR) -> None:
        self.factor = factor
        self.largest = 0.0

    def add(self, error_norm: F64Array, signal_norm: F64Array) -> int:
        """The first row of this block that diverged, or ``-1`` (the signal's largest
        size carries over to the next block)."""
        if error_norm.shape[0] == 0:
            return -1
        sig = np.where(np.isfinite(signal_norm), signal_norm, 0.0)
        run = np.maximum.accumulate(np.maximum(sig, 0.0))
        run = np.maximum(run, self.largest)
        self.largest = float(run[-1])
        with np.errstate(invalid="ignore", over="ignore"):
            bad = (run > 0.0) & (error_norm > self.factor * run)
        hit = np.flatnonzero(bad)
        return int(hit[0]) if hit.size else -1
