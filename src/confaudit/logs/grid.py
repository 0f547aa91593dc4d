"""Place decoded messages on the sample grid ``k = round((t - t0) / Ts)``.

Only indexing lives here: which message lands on which grid point (the first one in file
order when several do), and which grid points are left without a usable value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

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


#: Ways of bringing a channel onto a grid that is not its own (``--align``).
AlignRule = Literal["hold", "nearest"]
ALIGN_RULES: tuple[AlignRule, ...] = ("hold", "nearest")
#: An interval between two consecutive messages of a channel longer than this many of the
#: channel's regular intervals (:data:`DROPOUT_QUANTILE`) is a dropout: at least one
#: message is missing there.
DROPOUT_FACTOR = 1.5
#: The channel's regular interval for the dropout test: the smallest interval that at
#: least this fraction of its intervals do not exceed. A channel whose regular intervals
#: take a few values (PX4 alternates 2.5 and 5 ms) has no dropout at each long one; the
#: dropouts of a channel are seen while they are at most a tenth of its intervals.
DROPOUT_QUANTILE = (9, 10)


@dataclass(frozen=True)
class Timing:
    """The rate of one channel, from its own message times (the grid plays no part).

    Attributes
    ----------
    period_ns
        The median positive interval between consecutive messages (``None``: fewer than
        two distinct times).
    jitter_rms_ns, jitter_max_ns
        Root mean square and largest absolute deviation of the intervals that are not
        dropouts from ``period_ns``.
    dropouts
        Intervals longer than ``gap_ns``.
    dropout_messages
        Messages the dropouts lack: ``round(interval / M) - 1`` each, at least 1, ``M`` the
        mean of the intervals that are no dropouts.
    gap_ns
        The longest interval that is no dropout: :data:`DROPOUT_FACTOR` times the regular
        interval (the :data:`DROPOUT_QUANTILE` quantile of the intervals, at least the
        median); infinite without an interval.
    """

    period_ns: float | None
    jitter_rms_ns: float
    jitter_max_ns: float
    dropouts: int
    dropout_messages: int
    gap_ns: float = math.inf


def median_spacing_ns(times: I64Array) -> float | None:
    """The median positive interval of ``times`` (any order), ns; ``None`` without one."""
    steps = np.diff(np.sort(unsigned(times)))
    steps = steps[steps > 0]
    return float(np.asarray(np.median(steps))) if steps.size else None


def timing(times: I64Array) -> Timing:
    """The :class:`Timing` of a channel whose messages have the log times ``times``."""
    t = unsigned(times)
    if t.size > 1 and not bool(np.all(t[1:] >= t[:-1])):
        t = np.sort(t)  # in file order they are sorted as a rule
    steps = np.diff(t)
    values, counts = np.unique(steps[steps > 0], return_counts=True)
    return timing_of_spacings(values.astype(np.int64), counts.astype(np.int64))


def timing_of_spacings(values: I64Array, counts: I64Array) -> Timing:
    """The :class:`Timing` of a channel from its distinct positive intervals ``values``
    (ns, ascending) and how often each occurs (what a streaming pass counts)."""
    n = int(counts.sum())
    if n == 0:
        return Timing(None, 0.0, 0.0, 0, 0)
    cum = np.cumsum(counts)
    lo = int(values[int(np.searchsorted(cum, (n - 1) // 2, side="right"))])
    hi = int(values[int(np.searchsorted(cum, n // 2, side="right"))])
    period = (lo + hi) / 2  # the median: the middle interval, or the mean of the two
    num, den = DROPOUT_QUANTILE
    at = -(-num * n // den) - 1  # the ceil(q n)-th interval, in integers: exact in a pass
    regular = max(period, float(values[int(np.searchsorted(cum, at, side="right"))]))
    limit = DROPOUT_FACTOR * regular
    v = values.astype(np.float64)
    gap = v > limit
    dev = v[~gap] - period
    weight = counts[~gap].astype(np.float64)
    # the mean regular interval, in integers (exact): a dropout lacks as many messages as
    # fit into it at the channel's own rhythm, also where its intervals take a few values
    kept, times = values[~gap], counts[~gap]
    if float(kept[-1]) * float(times.sum()) < 2.0**62:
        size = int(np.dot(kept, times))  # int64 without overflow
    else:
        size = sum(a * b for a, b in zip(kept.tolist(), times.tolist(), strict=True))
    mean = size / int(times.sum())
    lacking = np.maximum(np.rint(v[gap] / mean) - 1, 1) * counts[gap]
    normal = float(weight.sum())
    return Timing(
        period_ns=period,
        jitter_rms_ns=float(np.sqrt(np.sum(weight * dev * dev) / normal)) if normal else 0.0,
        jitter_max_ns=float(np.max(np.abs(dev))) if dev.size else 0.0,
        dropouts=int(counts[gap].sum()),
        dropout_messages=int(lacking.sum()),
        gap_ns=limit,
    )


@dataclass(frozen=True, eq=False)
class Alignment:
    """Which message of a channel gives each grid point its value.

    Attributes
    ----------
    rows
        ``(samples,)``: the row (file order) of the message used at each grid point, ``-1``
        where the channel has no value there.
    own
        ``(samples,)``: the message used lies on that grid point itself (its rounded grid
        index), rather than being held or taken from a neighbour.
    unused
        Messages on the grid that no grid point uses (a later one on the same grid point
        supersedes them, or a nearer one is taken).
    outside
        Messages before ``t0`` or past the end of the grid.
    off_grid
        Messages more than a quarter sample away from their grid point.
    exact
        Every grid point has one message of its own, in file order (the rows are what
        :func:`place` gives, by either rule).
    """

    rows: I64Array
    own: BoolArray
    unused: int
    outside: int
    off_grid: int
    exact: bool = False


def align(
    times: I64Array,
    t0: int,
    ts_ns: float,
    samples: int,
    rule: AlignRule,
    period_ns: float | None,
    gap_ns: float | None = None,
) -> Alignment:
    """Bring a channel with message times ``times`` (file order) onto the grid
    ``t0 + k Ts``, ``0 <= k < samples``, by ``rule`` (docs/log-layout.md, "Channels at
    different rates").

    ``hold`` (zero-order hold): grid point ``k`` takes the latest message whose rounded grid
    index ``round((t - t0)/Ts)`` is at most ``k`` (of several on one point the last), until
    the channel's next message; across a dropout (an interval beyond ``gap_ns``,
    :attr:`Timing.gap_ns`; default :data:`DROPOUT_FACTOR` periods ``P``) and after the last
    message a value is held only on grid points less than ``P`` after its own, the rest
    are missing. ``nearest``: grid
    point ``k`` takes the message nearest in time (the earlier on a tie); within half a
    sample of the grid point always, farther only when the interval around the grid point
    is not a dropout or the message is less than ``P/2`` away. Messages outside
    ``[t0 - Ts/2, t0 + (samples - 1/2) Ts)`` are left out (counted in ``outside``).
    """
    period = float(ts_ns if period_ns is None else period_ns)
    limit = DROPOUT_FACTOR * period if gap_ns is None else float(gap_ns)
    k_all = grid_index(times, t0, ts_ns)
    rel_all = relative(times, t0)
    off_grid = int(np.count_nonzero(np.abs(rel_all - k_all * ts_ns) > ts_ns / 4))
    inside = np.flatnonzero((k_all >= 0) & (k_all < samples))
    if inside.size == samples and _one_each(k_all[inside], rel_all[inside], ts_ns):
        # a channel at the grid's rate and phase: each grid point its own message, nearer
        # to it than any other (|residual| < Ts/2), which both rules take
        return Alignment(
            rows=inside.astype(np.int64),
            own=np.ones(samples, bool),
            unused=0,
            outside=int(times.size - inside.size),
            off_grid=off_grid,
            exact=True,
        )
    order = inside[np.argsort(rel_all[inside], kind="stable")]
    t = rel_all[order].astype(np.float64)
    k = k_all[order]
    points = np.arange(samples, dtype=np.int64)
    g = points * ts_ns
    rows = np.full(samples, -1, np.int64)
    own = np.zeros(samples, bool)
    if order.size:
        gap_after = np.concatenate((np.diff(t) > limit, [True]))
        if rule == "hold":
            i = np.searchsorted(k, points, side="right") - 1
            has = i >= 0
            ic = np.maximum(i, 0)
            mine = has & (k[ic] == points)
            held = has & ~mine & (~gap_after[ic] | ((points - k[ic]) * ts_ns < period))
            ok = mine | held
        else:
            right = np.searchsorted(t, g, side="left")
            left = right - 1
            lc, rc = np.maximum(left, 0), np.minimum(right, t.size - 1)
            d_left = np.where(left >= 0, g - t[lc], np.inf)
            d_right = np.where(right < t.size, t[rc] - g, np.inf)
            take_left = d_left <= d_right
            ic = np.where(take_left, lc, rc)
            dist = np.minimum(d_left, d_right)
            # the interval around the grid point, between its two neighbours
            inner = (left >= 0) & (right < t.size) & ~gap_after[lc]
            mine = k[ic] == points
            ok = mine | (dist <= ts_ns / 2) | inner | (dist < period / 2)
        taken = ic[ok]
        rows[ok] = order[taken]
        own = ok & mine
        # the index taken never decreases along the grid: count its changes
        used = int(np.count_nonzero(np.diff(taken))) + 1 if taken.size else 0
    else:
        used = 0
    return Alignment(
        rows=rows,
        own=own,
        unused=int(inside.size - used),
        outside=int(times.size - inside.size),
        off_grid=off_grid,
    )


def _one_each(k: I64Array, rel: I64Array, ts_ns: float) -> bool:
    """Whether ``k`` is ``0, 1, ..., n - 1`` and every time strictly within half a sample
    of its grid point."""
    if not k.size or k[0] != 0 or not bool(np.all(np.diff(k) == 1)):
        return False
    return bool(np.all(np.abs(rel - k * ts_ns) < ts_ns / 2))


def placed_rows(placement: Placement, samples: int) -> I64Array:
    """``(samples,)``: the row of the message :func:`place` put on each grid point, or -1."""
    rows = np.full(samples, -1, np.int64)
    rows[placement.k] = placement.rows
    return rows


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
