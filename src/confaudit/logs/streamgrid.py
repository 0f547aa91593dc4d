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

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from confaudit.logs import grid
from confaudit.logs.fastpath import F64Array, I64Array

#: Rows a lagging topic may be behind the most advanced one before its rows are final.
LAG = 1 << 16
#: Rows handed on at once (fewer at the end).
BATCH = 1 << 16
#: Distinct spacings kept exactly (a regular clock has one or two).
SPACINGS = 1 << 16

RowSink = Callable[[F64Array, F64Array | None, F64Array | None], None]


class NotStreamable(Exception):
    """The log cannot be read in one pass in order (the reason says why)."""


@dataclass
class Spacing:
    """The positive spacings of a non-decreasing series of log times, counted exactly
    while there are at most :data:`SPACINGS` distinct ones."""

    counts: dict[int, int] = field(default_factory=dict)
    last: int | None = None
    overflow: bool = False

    def add(self, times: I64Array) -> None:
        if not times.size:
            return
        t = times if self.last is None else np.concatenate([[self.last], times])
        self.last = int(times[-1])
        steps = np.diff(t)
        steps = steps[steps > 0]
        if self.overflow or not steps.size:
            return
        values, counts = np.unique(steps, return_counts=True)
        for v, c in zip(values.tolist(), counts.tolist(), strict=True):
            self.counts[v] = self.counts.get(v, 0) + c
        if len(self.counts) > SPACINGS:
            self.overflow = True

    def median_seconds(self) -> float | None:
        """``float(np.median(steps)) / 1e9`` as :mod:`.assemble` computes it."""
        if self.overflow:
            raise NotStreamable("the log times are too irregular to tell the spacing in one pass")
        n = sum(self.counts.values())
        if n == 0:
            return None
        values = sorted(self.counts)
        cum = np.cumsum([self.counts[v] for v in values])
        lo = values[int(np.searchsorted(cum, (n - 1) // 2, side="right"))]
        hi = values[int(np.searchsorted(cum, n // 2, side="right"))]
        middle = np.array([lo] if n % 2 else [lo, hi], dtype=np.int64)
        return float(np.mean(middle)) / 1e9


@dataclass
class Placed:
    """What placing one topic's messages left behind (:class:`.grid.Placement`'s counts)."""

    messages: int = 0
    duplicates: int = 0
    outside: int = 0
    off_grid: int = 0
    first_time: int | None = None
    last_time: int | None = None
    last_k: int = -1


class _Role:
    """One topic's pending rows: values and whether each row got a message."""

    def __init__(self, width: int, cap: int) -> None:
        self.width = width
        self.values = np.full((cap, width), np.nan)
        self.filled = np.zeros(cap, bool)
        self.bad = np.zeros(cap, bool)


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
    ) -> None:
        self.t0, self.ts_ns, self.samples, self.lo, self.hi = t0, ts_ns, samples, lo, hi
        self.roles = roles
        self.sink = sink
        self.cap = LAG + 2 * BATCH
        self.pending: dict[int, _Role] = {}
        self.widths: list[int | None] = list(widths) if widths else [None] * len(roles)
        self.placed = [Placed() for _ in roles]
        self.base = 0  # rows below are handed on
        self.used = 0  # rows base .. base + used - 1 may hold something
        self.spacing = Spacing()
        self.frontier = [-1] * len(roles)
        # window statistics
        self.missing = 0
        self.nonfinite = 0
        self.ranges: list[tuple[int, int]] = []
        self.run_start: int | None = None

    # -- messages -------------------------------------------------------------------------------

    def add(self, j: int, times: I64Array, values: F64Array) -> None:
        """The messages of topic ``j`` of one block (file order)."""
        p = self.placed[j]
        n = times.shape[0]
        if n == 0:
            return
        if (p.last_time is not None and times[0] < p.last_time) or np.any(np.diff(times) < 0):
            raise NotStreamable(f"the log times of {self.roles[j]} go back in file order")
        if p.first_time is None:
            p.first_time = int(times[0])
        p.last_time = int(times[-1])
        p.messages += n
        if j == 0:
            self.spacing.add(times)
        k = grid.grid_index(times, self.t0, self.ts_ns)
        residual = (times - self.t0) - k * self.ts_ns
        p.off_grid += int(np.count_nonzero(np.abs(residual) > self.ts_ns / 4))
        keep = (k >= 0) & (k < self.samples)
        p.outside += int(n - np.count_nonzero(keep))
        k, values = k[keep], values[keep]
        if not k.size:
            return
        first = np.ones(k.size, bool)
        first[1:] = k[1:] != k[:-1]
        first[0] = k[0] != p.last_k
        p.duplicates += int(k.size - np.count_nonzero(first))
        k, values = k[first], values[first]
        if not k.size:
            return
        p.last_k = int(k[-1])
        if k[0] < self.base:
            raise NotStreamable(f"{self.roles[j]} fills grid points already handed on")
        if self.widths[j] is None:
            self.widths[j] = int(values.shape[1])
        elif self.widths[j] != values.shape[1]:
            raise NotStreamable(f"{self.roles[j]} holds vectors of another width than expected")
        role = self.pending.get(j)
        if role is None:
            role = self.pending[j] = _Role(int(values.shape[1]), self.cap)
        top = int(k[-1]) - self.base
        if top >= self.cap:
            self._emit(int(k[-1]) - self.cap + 1)
            top = int(k[-1]) - self.base
        at = k - self.base
        role.values[at] = values
        role.filled[at] = True
        role.bad[at] = ~np.isfinite(values).all(axis=1)
        self.used = max(self.used, top + 1)
        self.frontier[j] = max(self.frontier[j], int(k[-1]))

    def settle(self) -> None:
        """Hand on the rows no topic can add to any more, if there are a batch of them."""
        done = max(min(self.frontier), max(self.frontier) - LAG)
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
        """Hand on rows ``base .. upto - 1`` (those in the window) and drop them."""
        upto = min(upto, self.samples)
        while self.base < upto:
            b = min(upto - self.base, BATCH)
            self._rows(b)

    def _rows(self, b: int) -> None:
        base = self.base
        meas = [j for j, r in enumerate(self.roles) if r == "measurement"]
        y = np.hstack([self._take(j, b) for j in meas])
        bad = np.zeros(b, bool)
        for j in meas:
            role = self.pending.get(j)
            if role is not None:
                bad |= role.bad[:b]
        extra = {r: self._take(j, b) for j, r in enumerate(self.roles) if r != "measurement"}
        a0, a1 = max(self.lo, base), min(self.hi, base + b)
        if a0 < a1:
            s = slice(a0 - base, a1 - base)
            yw = y[s]
            usable: np.ndarray = np.asarray(np.isfinite(yw).all(axis=1))
            yw[~usable] = np.nan
            self._window_stats(usable, bad[s], a0)
            xc = extra.get("controller_state")
            u = extra.get("actuator")
            self.sink(yw, None if xc is None else xc[s], None if u is None else u[s])
        self._shift(b)

    def _take(self, j: int, b: int) -> F64Array:
        role = self.pending.get(j)
        if role is None:
            return np.full((b, self._width(j)), np.nan)
        return role.values[:b].copy()

    def _shift(self, b: int) -> None:
        live = max(self.used - b, 0)
        for role in self.pending.values():
            if live:
                role.values[:live] = role.values[b : b + live]
                role.filled[:live] = role.filled[b : b + live]
                role.bad[:live] = role.bad[b : b + live]
            stop = max(self.used, live)
            role.values[live:stop] = np.nan
            role.filled[live:stop] = False
            role.bad[live:stop] = False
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
