"""The grid of a log that streams past: messages placed on ``k = round((t - t0)/Ts)`` in order.

:class:`RowAssembler` takes, block by block, the decoded messages of every topic the
reader was asked for (the measurement topics side by side, the controller state, the
actuator), places each on its grid point as :mod:`.grid` does (the first message per
point kept, the others counted as duplicates; messages off the grid counted), and hands
on the rows of the grid in order as soon as no topic can still add to them, in batches:
a row is final once every topic has passed it, or once the most advanced topic is
:data:`LAG` rows beyond it. The counts a message leaves behind (duplicates, outside,
off the grid, the first measurement topic's spacing) are kept for the checks at the end.

This needs each topic's log times in file order to be non-decreasing and the topics not
to lag far behind each other (any log written as it was recorded); a log that breaks
that raises :class:`NotStreamable`, and the caller reads it into memory instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit import _exactsum as es
from confaudit._validate import any_rows, finite_rows
from confaudit.logs import _place_kernels as pk
from confaudit.logs import grid
from confaudit.logs.fastpath import F64Array, I64Array

#: Rows a lagging topic may be behind the most advanced one before its rows are final.
LAG = 1 << 16
#: Rows handed on at once (fewer at the end).
BATCH = 1 << 16

RowSink = Callable[[F64Array, F64Array | None, F64Array | None], None]


class NotStreamable(Exception):
    """The log cannot be read in one pass in order (the reason says why)."""


class Spacing:
    """The positive spacings of a non-decreasing series of log times, counted exactly
    while there are at most :data:`._place_kernels.SPACINGS` distinct ones (the arrays the
    placement kernel counts into), and, for a log whose times jitter more than that,
    against the bounds of the spacings that agree with a stated sample time."""

    def __init__(self, stated: float | None = None) -> None:
        self.head = np.zeros(grid.PHASE_MESSAGES, np.int64)
        self.prev = np.zeros(1, np.int64)
        self.values = np.zeros(pk.SPACINGS, np.int64)
        self.counts = np.zeros(pk.SPACINGS, np.int64)
        self.state = np.zeros(pk.SP_STATE, np.int64)
        self.state[pk.SP_LO] = self.state[pk.SP_HI] = -1
        self.stated = stated
        if stated is not None:
            self.state[pk.SP_LO], self.state[pk.SP_HI] = agreeing_spacings(stated)

    def add(self, times: I64Array) -> None:
        pk.spacing_times(times, self.prev, self.values, self.counts, self.state, self.head)

    @property
    def exact(self) -> bool:
        """Whether every spacing is counted (the median is known)."""
        return not self.state[pk.SP_OVERFLOW]

    def median_seconds(self) -> float | None:
        """``float(np.median(steps)) / 1e9`` as :mod:`.assemble` computes it."""
        if not self.exact:
            raise NotStreamable("the log times are too irregular to tell the spacing in one pass")
        d = int(self.state[pk.SP_DISTINCT])
        order = np.argsort(self.values[:d], kind="stable")
        values, counts = self.values[:d][order], self.counts[:d][order]
        n = int(counts.sum())
        if n == 0:
            return None
        cum = np.cumsum(counts)
        lo = int(values[int(np.searchsorted(cum, (n - 1) // 2, side="right"))])
        hi = int(values[int(np.searchsorted(cum, n // 2, side="right"))])
        middle = np.array([lo] if n % 2 else [lo, hi], dtype=np.int64)
        return float(np.mean(middle)) / 1e9

    def uncertainty(self) -> float:
        """:func:`.grid.spacing_uncertainty` of the spacings counted (all of them:
        :attr:`exact`)."""
        d = int(self.state[pk.SP_DISTINCT])
        return grid.spacing_uncertainty(self.values[:d], self.counts[:d])

    def agrees(self) -> bool:
        """Whether the median spacing agrees with the stated sample time (when the
        spacings were too many to keep: from the counts below and above its bounds).

        Raises :class:`NotStreamable` when the counts cannot tell: the two middle
        spacings straddle a bound."""
        s = self.state
        n, below, above = int(s[pk.SP_TOTAL]), int(s[pk.SP_BELOW]), int(s[pk.SP_ABOVE])
        if self.stated is None or n == 0:
            raise NotStreamable("no stated sample time to hold the spacing to")
        if n % 2:
            mid = (n - 1) // 2
            return below <= mid and above <= mid
        a_in = below <= n // 2 - 1  # the lower middle spacing is within the bounds
        b_in = above <= n // 2 - 1  # the upper one is
        if a_in and b_in:
            return True
        if below >= n // 2 + 1 or above >= n // 2 + 1:
            return False  # both middle spacings below (or above) the bounds
        raise NotStreamable("the median spacing is at the edge of the stated sample time")

    def timeline_t0(self, ts_ns: float) -> int:
        """:attr:`.grid.Timeline.t0` of the times counted, for the sample time ``ts_ns``.

        One pass tells it where the times form one run (no spacing beyond
        :data:`.grid.MAX_GAP_SAMPLES` samples): it is the phase of the first times. Raises
        :class:`NotStreamable` otherwise (which run is the longest is known at the end)."""
        s = self.state
        if not s[pk.SP_SEEN]:
            raise NotStreamable("no measurement time was seen")
        if float(s[pk.SP_MAX]) > grid.MAX_GAP_SAMPLES * ts_ns:
            raise NotStreamable("the measurement times form more than one timeline")
        return grid.phase_t0(self.head[: min(int(s[pk.SP_N]), self.head.size)], ts_ns)


def agreeing_spacings(stated: float) -> tuple[int, int]:
    """The integer spacings ``d`` (ns) with which ``stated`` agrees, as
    :func:`.assemble.choose_sample_time` decides it: ``[lo, hi]`` (empty: ``lo > hi``)."""
    from confaudit.logs.assemble import SAMPLE_TIME_RTOL

    def ok(d: int) -> bool:
        return not abs(stated - d / 1e9) > SAMPLE_TIME_RTOL * stated

    centre = round(stated * 1e9)
    if not ok(centre):
        return 0, -1  # a sample time of a nanosecond or less: nothing agrees
    reach = int(stated * 1e9 * SAMPLE_TIME_RTOL) + 2
    bad_lo, bad_hi = centre - 2 * reach, centre + 2 * reach
    while ok(bad_lo):
        bad_lo -= reach
    while ok(bad_hi):
        bad_hi += reach
    lo, hi = centre, centre  # ok(lo), ok(hi); not ok(bad_lo), not ok(bad_hi)
    while lo - bad_lo > 1:
        mid = (lo + bad_lo) // 2
        lo, bad_lo = (mid, bad_lo) if ok(mid) else (lo, mid)
    while bad_hi - hi > 1:
        mid = (hi + bad_hi) // 2
        hi, bad_hi = (mid, bad_hi) if ok(mid) else (hi, mid)
    return lo, hi


@dataclass(frozen=True)
class Placed:
    """What placing one topic's messages left behind (:class:`.grid.Placement`'s counts)."""

    messages: int
    duplicates: int
    outside: int
    off_grid: int
    first_time: int | None
    last_time: int | None


class _Role:
    """One topic's pending rows: values and whether each row got a message (its own
    arrays, or views of the assembler's shared ones)."""

    def __init__(
        self, width: int, cap: int, views: tuple[F64Array, Any, Any] | None = None
    ) -> None:
        self.width = width
        if views is None:
            self.values = np.full((cap, width), np.nan)
            self.filled = np.zeros(cap, bool)
            self.bad = np.zeros(cap, bool)
        else:
            self.values, self.filled, self.bad = views


class RowAssembler:
    """Places messages on the grid ``k = round((t - t0) / ts_ns)``, ``0 <= k < samples``,
    and hands the rows ``[lo, hi)`` on to ``sink`` in order (module docstring).

    ``roles`` names the topics: ``measurement`` topics first (their columns side by side
    make ``y``), then ``controller_state`` and ``actuator`` if read; ``widths`` what each
    will hold (``None``: learnt from its first message).
    """

    def __init__(
        self,
        t0: int,
        ts_ns: float,
        samples: int,
        lo: int,
        hi: int,
        roles: list[str],
        sink: RowSink,
        widths: list[int | None] | None = None,
        stated: float | None = None,
    ) -> None:
        self.t0, self.ts_ns, self.samples, self.lo, self.hi = t0, ts_ns, samples, lo, hi
        self.roles = roles
        self.sink = sink
        self.cap = LAG + 2 * BATCH
        self.pending: dict[int, _Role] = {}
        self.widths: list[int | None] = list(widths) if widths else [None] * len(roles)
        # per topic (the columns of _place_kernels): counts, times, last grid point, frontier
        self.state = np.zeros((len(roles), pk.STATE_COLUMNS), np.int64)
        self.state[:, pk.LAST_K] = -1
        self.state[:, pk.FRONTIER] = -1
        self.base = 0  # rows below are handed on
        self.used = 0  # rows base .. base + used - 1 may hold something
        self.spacing = Spacing(stated)
        # the measurement topics' deviations from their grid points: exact sum of squares
        # and largest (the time jitter, as :meth:`.assemble.Assembler.run` reports it)
        self.n_meas = sum(1 for r in roles if r == "measurement")
        self.jitter_sum = es.new_sum()
        self.jitter_max = np.zeros(1)
        self.matrix: F64Array | None = None
        if all(w is not None for w in self.widths):
            # every width known: one matrix for all topics, which the kernel fills
            ws = [int(w) for w in self.widths if w is not None]
            self.cols = np.concatenate([[0], np.cumsum(ws)[:-1]]).astype(np.int64)
            self.matrix = np.full((self.cap, sum(ws)), np.nan)
            self.raw = self.matrix.view(np.uint8)
            self.filled = np.zeros((self.cap, len(roles)), bool)
            self.bad = np.zeros((self.cap, len(roles)), bool)
            for j, w in enumerate(ws):
                c = int(self.cols[j])
                views = (self.matrix[:, c : c + w], self.filled[:, j], self.bad[:, j])
                self.pending[j] = _Role(w, self.cap, views)
            self.kernel_widths = np.array(ws, np.int64)
        # window statistics
        self.missing = 0
        self.nonfinite = 0
        self.ranges: list[tuple[int, int]] = []
        self.run_start: int | None = None

    # -- messages -------------------------------------------------------------------------------

    def placed(self, j: int) -> Placed:
        s = self.state[j]
        seen = bool(s[pk.SEEN])
        return Placed(
            int(s[pk.MESSAGES]),
            int(s[pk.DUPLICATES]),
            int(s[pk.OUTSIDE]),
            int(s[pk.OFF_GRID]),
            int(s[pk.FIRST_TIME]) if seen else None,
            int(s[pk.LAST_TIME]) if seen else None,
        )

    def add(self, j: int, times: I64Array, values: F64Array) -> None:
        """The messages of topic ``j`` of one block (file order): the general path."""
        s = self.state[j]
        n = times.shape[0]
        if n == 0:
            return
        if (s[pk.SEEN] and times[0] < s[pk.LAST_TIME]) or np.any(np.diff(times) < 0):
            raise NotStreamable(f"the log times of {self.roles[j]} go back in file order")
        if not s[pk.SEEN]:
            s[pk.FIRST_TIME] = times[0]
            s[pk.SEEN] = 1
        s[pk.LAST_TIME] = times[-1]
        s[pk.MESSAGES] += n
        if j == 0:
            self.spacing.add(times)
        k = grid.grid_index(times, self.t0, self.ts_ns)
        residual = (times - self.t0) - k * self.ts_ns
        s[pk.OFF_GRID] += int(np.count_nonzero(np.abs(residual) > self.ts_ns / 4))
        keep = (k >= 0) & (k < self.samples)
        s[pk.OUTSIDE] += int(n - np.count_nonzero(keep))
        k, values, residual = k[keep], values[keep], residual[keep]
        if not k.size:
            return
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]
        first[0] = k[0] != s[pk.LAST_K]
        s[pk.DUPLICATES] += int(k.size - np.count_nonzero(first))
        k, values, residual = k[first], values[first], residual[first]
        if not k.size:
            return
        s[pk.LAST_K] = k[-1]
        if k[0] < self.base:
            raise NotStreamable(f"{self.roles[j]} fills grid points already handed on")
        if j < self.n_meas:
            d = residual / 1e9
            es.add_array(self.jitter_sum, np.ascontiguousarray(d * d))
            self.jitter_max[0] = max(self.jitter_max[0], float(np.max(np.abs(d))))
        role = self._role(j, int(values.shape[1]))
        top = int(k[-1]) - self.base
        if top >= self.cap:
            self._emit(int(k[-1]) - self.cap + 1)
            top = int(k[-1]) - self.base
        at = k - self.base
        role.values[at] = values
        role.filled[at] = True
        role.bad[at] = ~finite_rows(values)
        self.used = max(self.used, top + 1)
        s[pk.FRONTIER] = max(int(s[pk.FRONTIER]), int(k[-1]))

    def _role(self, j: int, width: int) -> _Role:
        if self.widths[j] is None:
            self.widths[j] = width
        elif self.widths[j] != width:
            raise NotStreamable(f"{self.roles[j]} holds vectors of another width than expected")
        role = self.pending.get(j)
        if role is None:
            role = self.pending[j] = _Role(width, self.cap)
        return role

    def place(
        self, block: Any, role_of: I64Array, kinds: I64Array, tags: I64Array, counts: I64Array
    ) -> bool:
        """The fixed-layout path for a whole block (:func:`._place_kernels.place_block`),
        its messages counted per channel into ``counts``; false (nothing counted or
        placed) when the block needs the general path."""
        if self.matrix is None:
            return False
        t = block.table
        while True:
            status, detail = pk.place_block(
                block.buf,
                t.channel,
                t.log_time,
                t.offset,
                t.length,
                role_of,
                kinds,
                tags,
                self.kernel_widths,
                self.cols,
                self.t0,
                self.ts_ns,
                self.samples,
                self.base,
                self.cap,
                self.matrix,
                self.raw,
                self.filled,
                self.bad,
                self.state,
                self.spacing.prev,
                self.spacing.values,
                self.spacing.counts,
                self.spacing.state,
                self.spacing.head,
                counts,
                self.n_meas,
                self.jitter_sum,
                self.jitter_max,
            )
            if status == pk.OK:
                top = int(self.state[:, pk.FRONTIER].max()) - self.base
                self.used = max(self.used, top + 1)
                return True
            if status == pk.SLOW:
                return False
            if status == pk.EMIT:
                self._emit(detail)
                continue
            what = "go back in file order" if status == pk.BACK else "fill handed-on grid points"
            raise NotStreamable(f"the messages of {self.roles[detail]} {what}")

    def jitter(self) -> tuple[float, float]:
        """``(rms, max)`` in seconds of the placed measurement messages' deviations from
        their grid points (``0, 0`` without any)."""
        n = sum(self._placed_count(j) for j in range(self.n_meas))
        if n == 0:
            return 0.0, 0.0
        return math.sqrt(es.value(self.jitter_sum) / n), float(self.jitter_max[0])

    def _placed_count(self, j: int) -> int:
        s = self.state[j]
        return int(s[pk.MESSAGES] - s[pk.DUPLICATES] - s[pk.OUTSIDE])

    def settle(self) -> None:
        """Hand on the rows no topic can add to any more, if there are a batch of them."""
        frontier = self.state[:, pk.FRONTIER]
        done = max(int(frontier.min()), int(frontier.max()) - LAG)
        if done - self.base >= BATCH:
            self._emit(done)

    def finish(self) -> None:
        """Hand on every remaining row of the grid."""
        while self.base < self.samples:
            self._emit(min(self.samples, self.base + BATCH))
        if self.run_start is not None:
            self.ranges.append((self.run_start - self.lo, self.hi - self.lo))
            self.run_start = None

    # -- rows -----------------------------------------------------------------------------------

    def _width(self, j: int) -> int:
        w = self.widths[j]
        if w is None:
            raise NotStreamable(f"{self.roles[j]} has no message before its rows are due")
        return w

    def _emit(self, upto: int) -> None:
        """Hand on rows ``base .. upto - 1`` (those in the window) and drop them.

        Raises :class:`NotStreamable` when more than :data:`.grid.MAX_GAP_SAMPLES` of them
        lie past the last grid point any message filled: such a gap separates two
        timelines (:func:`.grid.timeline`), and which one is the log's is known only at
        the end; a pass never fills it row by row (31 years at 0.5 s are 2e9 rows).
        """
        upto = min(upto, self.samples)
        filled = max(int(self.state[:, pk.FRONTIER].max()) + 1, self.base)
        if upto - filled > grid.MAX_GAP_SAMPLES:
            raise NotStreamable(
                f"a gap of more than {grid.MAX_GAP_SAMPLES} samples without a message"
            )
        while self.base < upto:
            b = min(upto - self.base, BATCH)
            self._rows(b)

    def _rows(self, b: int) -> None:
        base = self.base
        y, bad, extra = self._columns(b)
        a0, a1 = max(self.lo, base), min(self.hi, base + b)
        if a0 < a1:
            s = slice(a0 - base, a1 - base)
            yw = y[s]
            usable = finite_rows(yw)
            yw[~usable] = np.nan
            self._window_stats(usable, bad[s], a0)
            xc = extra.get("controller_state")
            u = extra.get("actuator")
            self.sink(yw, None if xc is None else xc[s], None if u is None else u[s])
        self._shift(b)

    def _columns(self, b: int) -> tuple[F64Array, np.ndarray, dict[str, F64Array]]:
        """Copies of the first ``b`` pending rows: ``y`` (the measurement topics side by
        side), whether a measurement message there was not finite, and the other roles'."""
        meas = [j for j, r in enumerate(self.roles) if r == "measurement"]
        if self.matrix is not None:
            # every topic in one matrix, the measurements' columns first: one copy
            rows = self.matrix[:b].copy()
            n_y = int(sum(int(self.kernel_widths[j]) for j in meas))
            bad = any_rows(self.bad[:b, : len(meas)])
            extra = {
                r: rows[:, int(self.cols[j]) : int(self.cols[j] + self.kernel_widths[j])]
                for j, r in enumerate(self.roles)
                if r != "measurement"
            }
            return rows[:, :n_y], bad, extra
        y = np.hstack([self._take(j, b) for j in meas])
        bad = np.zeros(b, bool)
        for j in meas:
            role = self.pending.get(j)
            if role is not None:
                bad |= role.bad[:b]
        extra = {r: self._take(j, b) for j, r in enumerate(self.roles) if r != "measurement"}
        return y, bad, extra

    def _take(self, j: int, b: int) -> F64Array:
        role = self.pending.get(j)
        if role is None:
            return np.full((b, self._width(j)), np.nan)
        return role.values[:b].copy()

    def _shift(self, b: int) -> None:
        live = max(self.used - b, 0)
        stop = max(self.used, live)
        if self.matrix is not None:
            # the topics' pending rows are views of one matrix: move it at once
            arrays: list[np.ndarray] = [self.matrix, self.filled, self.bad]
        else:
            arrays = [a for r in self.pending.values() for a in (r.values, r.filled, r.bad)]
        for a in arrays:
            if live:
                a[:live] = a[b : b + live]
            a[live:stop] = np.nan if a.dtype == np.float64 else False
        self.base += b
        self.used = live

    def _window_stats(self, usable: np.ndarray, bad: np.ndarray, k0: int) -> None:
        self.missing += int(np.count_nonzero(~usable))
        self.nonfinite += int(np.count_nonzero(bad))
        before = 0 if self.run_start is not None else 1
        d = np.diff(np.concatenate(([before], usable.astype(np.int8))))
        for e in np.flatnonzero(d).tolist():
            if d[e] < 0:  # a run of unusable rows starts here
                self.run_start = k0 + e
            else:
                assert self.run_start is not None
                self.ranges.append((self.run_start - self.lo, k0 + e - self.lo))
                self.run_start = None


#: Distinct intervals between consecutive messages a pass counts per channel; a channel
#: with more (log times that jitter at the nanosecond) is read into memory.
RATE_SPACINGS = 1 << 16
#: Messages a :class:`ChannelPass` gathers before it reads them (one numpy pass a batch).
RATE_BATCH = 1 << 16


class ChannelPass:
    """One channel's messages as a pass sees them, without keeping them (8 bytes a message
    would grow with the log): its distinct intervals counted (its rate, exactly as
    :func:`.grid.timing` gives it), its grid points in the window, and the closest that
    an alignment rule (:func:`.grid.align`) comes to giving a value to a grid point that
    the placement leaves empty; :meth:`placement_holds` tells at the end whether the rule
    gives exactly what the placement gave."""

    def __init__(
        self, t0: int, ts_ns: float, samples: int, lo: int, hi: int, rule: grid.AlignRule
    ) -> None:
        self.t0, self.ts_ns, self.samples, self.lo, self.hi = t0, ts_ns, samples, lo, hi
        self.nearest = rule == "nearest"
        self.table: dict[int, int] = {}
        self.prev_t: int | None = None
        self.prev_k: int | None = None  # the last message on the grid: its point and time
        self.prev_rel = 0.0
        self.first: tuple[int, float] | None = None
        self.in_window = 0  # grid points of the window with a message of their own
        self.min_interval = math.inf  # across an empty grid point
        self.min_dist = math.inf  # of an empty grid point from its nearer neighbour
        self.half = False  # a message half a sample or more from its grid point
        self.pending: list[I64Array] = []
        self.held = 0

    def add(self, times: I64Array) -> None:
        """The channel's messages of one block, in file order (non-decreasing times)."""
        if times.size:
            self.pending.append(times)
            self.held += int(times.size)
            if self.held >= RATE_BATCH:
                self.flush()

    def flush(self) -> None:
        """Read the messages gathered."""
        if not self.pending:
            return
        times = np.concatenate(self.pending) if len(self.pending) > 1 else self.pending[0]
        self.pending, self.held = [], 0
        t = times.view(np.uint64)
        steps = np.diff(t) if self.prev_t is None else np.diff(t, prepend=np.uint64(self.prev_t))
        steps = steps[steps > 0]
        if steps.size:
            table = self.table
            first, last = int(steps.min()), int(steps.max())
            if first == last:  # a log on its clock: one interval
                table[first] = table.get(first, 0) + int(steps.size)
            else:
                values, counts = np.unique(steps, return_counts=True)
                for v, c in zip(values.tolist(), counts.tolist(), strict=True):
                    table[v] = table.get(v, 0) + c
            if len(table) > RATE_SPACINGS:
                raise NotStreamable("a channel's intervals are too many to count in one pass")
        self.prev_t = int(t[-1])
        ts = self.ts_ns
        rel_i = grid.relative(times, self.t0)
        k = np.rint(rel_i / ts).astype(np.int64)  # grid.grid_index
        if not (k[0] >= 0 and k[-1] < self.samples):  # non-decreasing: else all inside
            keep = (k >= 0) & (k < self.samples)
            k, rel_i = k[keep], rel_i[keep]
            if not k.size:
                return
        rel = rel_i.astype(np.float64)
        if self.nearest and bool(np.any(np.abs(rel - k * ts) >= ts / 2)):
            self.half = True
        if self.prev_k is None:
            self.first = (int(k[0]), float(rel[0]))
            dk = np.diff(k)
            fresh = int(k[0])  # the first grid point that is new in this batch
        else:
            dk = np.diff(k, prepend=self.prev_k)
            fresh = self.prev_k + 1
        if dk.size and int(dk.min()) == 1 == int(dk.max()):
            # one message a grid point, none left out: the points fresh .. k[-1]
            self.in_window += max(0, min(int(k[-1]) + 1, self.hi) - max(fresh, self.lo))
        else:
            new = dk != 0 if self.prev_k is not None else np.concatenate(([True], dk != 0))
            self.in_window += int(np.count_nonzero(new & (k >= self.lo) & (k < self.hi)))
            kc = k if self.prev_k is None else np.concatenate(([self.prev_k], k))
            rc = rel if self.prev_k is None else np.concatenate(([self.prev_rel], rel))
            gap = np.flatnonzero(kc[1:] - kc[:-1] >= 2)
            if gap.size:
                before, after = rc[gap], rc[gap + 1]
                self.min_interval = min(self.min_interval, float(np.min(after - before)))
                near = np.minimum((kc[gap] + 1) * ts - before, after - (kc[gap + 1] - 1) * ts)
                self.min_dist = min(self.min_dist, float(np.min(near)))
        self.prev_k, self.prev_rel = int(k[-1]), float(rel[-1])

    def timing(self) -> grid.Timing:
        """:func:`.grid.timing` of the messages seen."""
        self.flush()
        values = np.array(sorted(self.table), dtype=np.int64)
        counts = np.array([self.table[int(v)] for v in values], dtype=np.int64)
        return grid.timing_of_spacings(values, counts)

    def missing(self) -> int:
        """Grid points of the window without a message of their own."""
        self.flush()
        return self.hi - self.lo - self.in_window

    def placement_holds(
        self, rule: grid.AlignRule, duplicates: int, period: float, gap: float
    ) -> bool:
        """Whether ``rule`` gives every grid point the message the placement gave it (the
        first of its own, none where it has none): no duplicates, no message half a sample
        off, and no empty grid point that the rule would fill (``period`` and ``gap``: the
        channel's :attr:`.grid.Timing.period_ns` and :attr:`.grid.Timing.gap_ns`)."""
        self.flush()
        if duplicates or self.prev_k is None or self.first is None:
            return not duplicates
        ts = self.ts_ns
        gaps = math.isfinite(self.min_interval)
        normal = gaps and self.min_interval <= gap
        tail = self.prev_k < self.samples - 1
        if rule == "hold":
            return not (normal or ((gaps or tail) and ts < period))
        if self.half or normal:  # (half is followed for nearest only)
            return False
        dists = [self.min_dist] if gaps else []
        if tail:
            dists.append((self.prev_k + 1) * ts - self.prev_rel)
        k0, r0 = self.first
        if k0 > 0:
            dists.append(r0 - (k0 - 1) * ts)
        return not any(d < period / 2 or d <= ts / 2 for d in dists)
