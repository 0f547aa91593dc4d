"""Decimated traces: what the plots and the ``.rrd`` keep of a per-sample series.

A :class:`Decimator` takes the rows of a series block by block, in order, and keeps for
each bucket ``[edges[b], edges[b+1])`` of samples the minimum and maximum of every
component (NaN ignored, as :func:`numpy.fmin` does), its mean over the finite values,
its first and last rows, and how many rows held a non-finite entry; it also keeps the
first :data:`HEAD` rows exactly, and the rows at which the series changes (the first and
last row of every run of bitwise identical rows, all non-finite rows alike) while there
are at most ``changes`` of them, so that a series that is constant most of the time (a
converged band, an error that is exactly zero) keeps its every value. Memory is fixed by
the number of buckets, never by the length of the log. The result does not depend on
how the series was cut into blocks (the kernels run through the rows in order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from confaudit._jit import kernel
from confaudit.model._display import compact_repr

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]

#: Rows kept exactly at the start of every trace (the report's "first samples" panels).
HEAD = 100
#: Buckets of a trace over the whole log: at most 10^5 by design; 2^15 keep the .rrd lean.
BUCKETS = 1 << 15
#: Change rows kept at most: a series that changes more often is kept as its buckets.
CHANGES = 1 << 14


def linear_edges(n: int, buckets: int = BUCKETS) -> I64Array:
    """Edges of ``ceil(n / w)`` buckets of ``w = ceil(n / buckets)`` samples over ``[0, n)``."""
    w = max(1, -(-n // buckets))
    return np.append(np.arange(0, n, w, dtype=np.int64), np.int64(n))


def log_edges(n: int, bins: int, linear_head: int = 20) -> I64Array:
    """Bin edges over ``[0, n)``, one per sample for the first ``linear_head``, then
    uniform in ``log k`` (for plots whose time axis is logarithmic)."""
    if n <= linear_head + bins:
        return np.arange(0, n + 1, dtype=np.int64)
    head = np.arange(0, linear_head, dtype=np.int64)
    tail = np.geomspace(linear_head, n, bins).round().astype(np.int64)
    return np.unique(np.concatenate([head, tail, [n]]))


def row_norm(a: F64Array) -> F64Array:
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


@dataclass(frozen=True, eq=False)
class Decimated:
    """A series of ``m`` components over samples ``[0, n)``, decimated.

    Attributes
    ----------
    edges
        Bucket ``b`` holds samples ``edges[b] .. edges[b+1] - 1``.
    lo, hi, mean, first, last
        ``(buckets, m)``: per bucket the smallest and largest value (NaN only if every
        value was NaN), the mean of the finite values (NaN if none), the first and last row.
    nonfinite
        Per bucket, the rows with a NaN or infinite entry.
    head
        The first ``min(n, HEAD)`` rows exactly.
    change_k, change_rows
        Every row at which the series changes (see module docstring), or ``None`` when
        there were more than the decimator kept.
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    n: int
    edges: I64Array
    lo: F64Array
    hi: F64Array
    mean: F64Array
    first: F64Array
    last: F64Array
    nonfinite: I64Array
    head: F64Array
    change_k: I64Array | None
    change_rows: F64Array | None

    @property
    def width(self) -> int:
        """The widest bucket (1: every sample is its own bucket)."""
        return int(np.max(np.diff(self.edges))) if self.edges.size > 1 else 1

    @property
    def m(self) -> int:
        return int(self.lo.shape[1])


@kernel()
def _buckets(
    values: F64Array,
    k0: int,
    edges: I64Array,
    lo: F64Array,
    hi: F64Array,
    sums: F64Array,
    counts: I64Array,
    first: F64Array,
    last: F64Array,
    nonfinite: I64Array,
    state: I64Array,
) -> None:  # pragma: no cover - compiled; tested against plain loops
    """Rows ``k0 ..`` of ``values`` into their buckets, a bucket's rows at a time
    (``state[0]``: the bucket the previous block ended in)."""
    n, m = values.shape
    nb = edges.shape[0] - 1
    b = state[0]
    r = 0
    while r < n and b < nb:
        k = k0 + r
        while b < nb and edges[b + 1] <= k:
            b += 1
        if b >= nb:
            break
        r1 = min(n, edges[b + 1] - k0)
        if k == edges[b]:
            for j in range(m):
                first[b, j] = values[r, j]
        for j in range(m):
            mn = lo[b, j]
            mx = hi[b, j]
            s = sums[b, j]
            c = counts[b, j]
            for q in range(r, r1):
                v = values[q, j]
                if v == v:  # not NaN
                    if not (mn <= v):  # also when mn is NaN (nothing yet)
                        mn = v
                    if not (mx >= v):
                        mx = v
                    if v - v == 0.0:  # finite
                        s += v
                        c += 1
            lo[b, j] = mn
            hi[b, j] = mx
            sums[b, j] = s
            counts[b, j] = c
            last[b, j] = values[r1 - 1, j]
        for q in range(r, r1):
            for j in range(m):
                v = values[q, j]
                if v - v != 0.0:
                    nonfinite[b] += 1
                    break
        r = r1
    state[0] = b


@kernel()
def _changes(
    values: F64Array,
    k0: int,
    change_k: I64Array,
    change_rows: F64Array,
    prev: F64Array,
    state: I64Array,
) -> None:  # pragma: no cover - compiled; tested against plain loops
    """The first and last row of every run of identical rows (non-finite rows alike) into
    ``change_k``/``change_rows``; ``state``: ``[1]`` rows kept (``-1``: too many),
    ``[2]`` whether ``prev`` holds a row, ``[3]`` the last row kept."""
    m = values.shape[1]
    cap = change_k.shape[0]
    for r in range(values.shape[0]):
        if state[1] < 0:
            return
        k = k0 + r
        bad = False
        for j in range(m):
            if not np.isfinite(values[r, j]):
                bad = True
        changed = state[2] == 0
        if not changed:
            pbad = False
            for j in range(m):
                if not np.isfinite(prev[j]):
                    pbad = True
            if pbad or bad:
                changed = pbad != bad
            else:
                for j in range(m):
                    if values[r, j] != prev[j] or (
                        values[r, j] == 0.0 and np.signbit(values[r, j]) != np.signbit(prev[j])
                    ):
                        changed = True
        if changed:
            n_kept = state[1]
            if state[2] != 0 and state[3] != k - 1:
                # the last row of the run that ends here
                if n_kept >= cap:
                    state[1] = -1
                    return
                change_k[n_kept] = k - 1
                for j in range(m):
                    change_rows[n_kept, j] = prev[j]
                n_kept += 1
            if n_kept >= cap:
                state[1] = -1
                return
            change_k[n_kept] = k
            for j in range(m):
                change_rows[n_kept, j] = values[r, j]
            state[1] = n_kept + 1
            state[3] = k
        for j in range(m):
            prev[j] = values[r, j]
        state[2] = 1


class Decimator:
    """Accumulates one series, block by block, into a :class:`Decimated` (module docstring)."""

    def __init__(self, m: int, edges: I64Array, changes: int = CHANGES) -> None:
        nb = edges.shape[0] - 1
        self.m = m
        self.edges = np.ascontiguousarray(edges, dtype=np.int64)
        self.n = int(self.edges[-1])
        self.lo = np.full((nb, m), np.nan)
        self.hi = np.full((nb, m), np.nan)
        self.sums = np.zeros((nb, m))
        self.counts = np.zeros((nb, m), np.int64)
        self.first = np.full((nb, m), np.nan)
        self.last = np.full((nb, m), np.nan)
        self.nonfinite = np.zeros(nb, np.int64)
        self.head = np.full((min(self.n, HEAD), m), np.nan)
        self.change_k = np.zeros(changes, np.int64)
        self.change_rows = np.zeros((changes, m))
        self.prev = np.zeros(m)
        self.state = np.zeros(4, np.int64)
        self.state[3] = -2
        if changes == 0:
            self.state[1] = -1

    def add(self, values: F64Array, k0: int) -> None:
        """Rows ``k0 .. k0 + len(values) - 1`` (the next ones)."""
        v = values if values.dtype == np.float64 else values.astype(np.float64)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if k0 < self.head.shape[0]:
            take = min(self.head.shape[0] - k0, v.shape[0])
            self.head[k0 : k0 + take] = v[:take]
        _buckets(
            v,
            k0,
            self.edges,
            self.lo,
            self.hi,
            self.sums,
            self.counts,
            self.first,
            self.last,
            self.nonfinite,
            self.state,
        )
        if self.state[1] >= 0:
            _changes(v, k0, self.change_k, self.change_rows, self.prev, self.state)

    def result(self) -> Decimated:
        kept = int(self.state[1])
        change_k = change_rows = None
        if kept >= 0 and self.change_k.shape[0] > 0:
            change_k, change_rows = self.change_k[:kept].copy(), self.change_rows[:kept].copy()
            last = self.n - 1
            if self.state[2] and (kept == 0 or change_k[-1] != last):
                # the last row of the last run
                change_k = np.append(change_k, np.int64(last))
                change_rows = np.vstack([change_rows, self.prev[None, :]])
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(self.counts > 0, self.sums / np.maximum(self.counts, 1), np.nan)
        return Decimated(
            n=self.n,
            edges=self.edges,
            lo=self.lo,
            hi=self.hi,
            mean=mean,
            first=self.first,
            last=self.last,
            nonfinite=self.nonfinite,
            head=self.head,
            change_k=change_k,
            change_rows=change_rows,
        )
