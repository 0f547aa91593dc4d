"""Place decoded messages on the sample grid ``k = round((t - t0) / Ts)``.

Only indexing lives here: which message lands on which grid point (the first one in file
order when several do), and which grid points are left without a usable value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from confaudit.logs.fastpath import F64Array, I64Array

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class Placement:
    """Where the messages of one series go.

    Attributes
    ----------
    k, rows
        Grid index and row of the series' values, one pair per grid point filled.
    duplicates
        Messages dropped because an earlier message (in file order) had the same ``k``.
    outside
        Messages before ``t0`` or past the end of the grid.
    off_grid
        Messages more than a quarter sample away from their grid point.
    """

    k: I64Array
    rows: I64Array
    duplicates: int
    outside: int
    off_grid: int


def relative(times: npt.NDArray[np.int64] | npt.NDArray[np.uint64], t0: int) -> I64Array:
    """``t - t0`` in nanoseconds, exact for any uint64 log times.

    Log times are unsigned 64-bit on disk and held as int64 bit patterns; the difference is
    taken modulo 2**64 and read as signed, which is exact whenever ``|t - t0| < 2**63``
    (292 years), also for a timeline that crosses 2**63 ns.
    """
    return (times.view(np.uint64) - np.uint64(t0)).view(np.int64)


def unsigned(times: npt.NDArray[np.int64] | npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """The log times as the unsigned values they are on disk."""
    return times.view(np.uint64)


#: A gap of more than this many sample times between two messages of a topic separates two
#: timelines: the one with the most messages is the log's, the others fall outside its grid
#: (a forged or corrupted log time must not stretch the grid over centuries).
MAX_GAP_SAMPLES = 1_000_000


@dataclass(frozen=True)
class Timeline:
    """Where the bulk of a topic's messages lie: first and last log time of the longest
    run without a gap beyond :data:`MAX_GAP_SAMPLES`, the grid phase of its messages, and
    how many messages lie outside it."""

    first: int
    last: int
    t0: int
    outliers: int


#: The first messages of a timeline whose median offset from the grid sets its phase.
PHASE_MESSAGES = 1001


def timeline(times: I64Array, ts_ns: float) -> Timeline:
    """The :class:`Timeline` of ``times`` (log times of one topic, any order)."""
    t = np.sort(unsigned(times))
    cut = np.flatnonzero(np.diff(t) > MAX_GAP_SAMPLES * ts_ns) + 1
    starts = np.concatenate(([0], cut))
    ends = np.concatenate((cut, [t.size]))
    best = int(np.argmax(ends - starts))
    run = t[starts[best] : ends[best]]
    first, last = int(run[0]), int(run[-1])
    return Timeline(first, last, phase_t0(run[:PHASE_MESSAGES], ts_ns), int(t.size - run.size))


def phase_t0(head: npt.NDArray[np.int64] | npt.NDArray[np.uint64], ts_ns: float) -> int:
    """Grid point 0 of a timeline whose first :data:`PHASE_MESSAGES` log times (sorted) are
    ``head``: its first time moved by the median offset of ``head`` from the grid points,
    so that one message off the phase (a forged time first in the log) cannot put every
    other message half a sample off the grid, while a streaming pass can tell it from
    the start of the log alone."""
    first = int(unsigned(head)[0])
    rel = relative(head, first).astype(np.float64)
    offset = float(np.median(rel - np.rint(rel / ts_ns) * ts_ns))
    return first + round(offset) if first + round(offset) >= 0 else first


def grid_index(times: I64Array, t0: int, ts_ns: float) -> I64Array:
    """``round((t - t0) / Ts)`` for nanosecond times (half-way cases to even)."""
    return np.rint(relative(times, t0) / ts_ns).astype(np.int64)


def place(times: I64Array, t0: int, ts_ns: float, samples: int | None) -> Placement:
    """Grid points of ``times``; keep the first message per point, in file order."""
    k = grid_index(times, t0, ts_ns)
    residual = relative(times, t0) - k * ts_ns
    off_grid = int(np.count_nonzero(np.abs(residual) > ts_ns / 4))
    keep = k >= 0
    if samples is not None:
        keep &= k < samples
    idx = np.flatnonzero(keep)
    kept = k[idx]
    if kept.size and bool(np.all(kept[1:] > kept[:-1])):
        uniq, first = kept, np.arange(kept.size)  # the usual case: in order, no duplicates
    else:
        uniq, first = np.unique(kept, return_index=True)
    return Placement(
        k=uniq.astype(np.int64),
        rows=idx[first].astype(np.int64),
        duplicates=int(idx.size - uniq.size),
        outside=int(k.size - idx.size),
        off_grid=off_grid,
    )


def fill(samples: int, values: F64Array, placement: Placement) -> F64Array:
    """A ``(samples, n)`` array, NaN where the series has no message."""
    k, rows = placement.k, placement.rows
    if k.size == samples and rows.size == values.shape[0] and bool(np.all(rows[1:] > rows[:-1])):
        return values.copy()  # every grid point filled, in order: k = 0..samples-1
    out = np.full((samples, values.shape[1]), np.nan)
    out[k] = values[rows]
    return out


def missing_ranges(usable: BoolArray) -> list[tuple[int, int]]:
    """Maximal runs ``[k0, k1)`` of grid points that are not usable."""
    bad = np.concatenate(([False], ~usable, [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(bad))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _weighted_median(values: npt.NDArray[np.float64], counts: I64Array) -> float:
    """``np.median(np.repeat(values, counts))`` without the repeat."""
    order = np.argsort(values, kind="stable")
    v, c = values[order], counts[order]
    n = int(c.sum())
    cum = np.cumsum(c)
    lo = float(v[int(np.searchsorted(cum, (n - 1) // 2, side="right"))])
    hi = float(v[int(np.searchsorted(cum, n // 2, side="right"))])
    return lo if n % 2 else float(np.mean(np.array([lo, hi])))


#: Standard errors of the median spacing within which a stated sample time agrees.
SPACING_STANDARD_ERRORS = 3.0


def spacing_uncertainty(values: I64Array, counts: I64Array) -> float:
    """How far (s) the median of the positive spacings ``values`` (ns, each ``counts``
    times) may lie from the true sample time because the times jitter:
    :data:`SPACING_STANDARD_ERRORS` standard errors of the median,
    ``3 sqrt(pi/2) sigma / sqrt(n)``, with ``sigma = 1.4826 MAD`` (the median absolute
    deviation of the spacings, robust to the long spacings of dropouts). Zero for
    spacings that do not jitter."""
    n = int(np.sum(counts))
    if n < 2:
        return 0.0
    v = values.astype(np.float64)
    mad = _weighted_median(np.abs(v - _weighted_median(v, counts)), counts)
    sigma = 1.4826 * mad
    return SPACING_STANDARD_ERRORS * math.sqrt(math.pi / 2) * sigma / math.sqrt(n) / 1e9
