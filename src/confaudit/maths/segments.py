"""Segments of a log where the loop is not the model, and the segments left to audit.

The paper's controller (eq. 2) updates ``xc(k+1) = Ac xc(k) + Bc y(k)`` and outputs
``u(k) = Cc xc(k) + Dc y(k)`` at every sample. A real controller departs from that
equation where it does not run (the vehicle is disarmed, the loop is switched off), where
its output is clipped to an actuator limit (saturation: ``u`` is not ``Cc xc + Dc y``,
and an anti-windup scheme changes ``xc`` as well) and where its output holds still (a
frozen output, an integrator that does not integrate). Over such samples no estimate of
``xc`` by the model's equations means anything, in either direction: a verdict drawn from
them is not about the controller. This module marks those samples, from the logged
actuator ``u`` and an optional activity flag, and gives the maximal runs of samples where
the loop may follow the model; the audit then reads the longest of them alone, because
the estimators' recursions need consecutive samples of the model's dynamics.

Kinds of excluded run, by priority (a sample takes the first that applies):

``inactive``
    The activity flag is zero (or not yet known) at the sample.
``saturated``
    Some channel of ``u`` is at or beyond an actuator limit (``u_j <= lower_j`` or
    ``u_j >= upper_j``, within :data:`EQUAL_RTOL` of the channel's scale), or, without
    limits for that channel, holds a constant value equal to its smallest or largest
    value in the log for at least ``min_run`` samples (a detected limit).
``constant``
    Some channel of ``u`` holds one value (within :data:`EQUAL_RTOL`) for at least
    ``min_run`` consecutive samples, and that value is not a limit.

:func:`find_segments` marks the samples of whole arrays; :class:`SegmentScan` finds the
same runs from blocks of ``u`` as an audit streams past, keeping only the runs, and
:func:`segmentation` combines runs, however found, into the record. No file access:
arrays in, a frozen record out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from confaudit.errors import ModelError

Kind = Literal["inactive", "saturated", "constant"]
KINDS: tuple[Kind, ...] = ("inactive", "saturated", "constant")
#: Relative tolerance (of a channel's largest absolute value) within which two values of
#: ``u`` count as the same and a value counts as at a limit.
EQUAL_RTOL = 1e-9
#: Consecutive samples of an unchanged output that make a ``constant`` run.
MIN_RUN = 20
#: Fewest samples of a segment that the audit reads.
MIN_SEGMENT_SAMPLES = 100
#: Default least fraction of the log the audited segment must hold.
MIN_ACTIVE_FRACTION = 0.5

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Excluded:
    """A maximal run ``[start, stop)`` of samples of one kind (see the module docstring);
    ``channels``: the 0-based columns of ``u`` that made it (empty for ``inactive``)."""

    kind: Kind
    start: int
    stop: int
    channels: tuple[int, ...] = ()

    @property
    def samples(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class Segmentation:
    """Where the loop is the model in a log of ``samples`` grid points.

    Attributes
    ----------
    excluded
        The excluded runs, in order.
    active
        The maximal runs ``(start, stop)`` of samples that are not excluded.
    audited
        The longest active run (the whole log when nothing is excluded), or ``None`` when
        some run is excluded and the longest active one is too short to answer (fewer than
        :data:`MIN_SEGMENT_SAMPLES` samples or less than ``min_active`` of the log).
    min_active
        The least fraction of the log the audited run must hold.
    limits_from
        ``model`` (the model file's ``[actuator_limits]``), ``detected`` (constant
        extremes) or ``none`` (no actuator logged).
    t0_ns, sample_time
        Log time of sample 0 and the sample time, for the times of the runs.
    active_flag
        The ``TOPIC:FIELD`` that said where the controller runs, or ``None``.
    """

    samples: int
    excluded: tuple[Excluded, ...]
    active: tuple[tuple[int, int], ...]
    audited: tuple[int, int] | None
    min_active: float
    limits_from: Literal["model", "detected", "none"]
    t0_ns: int = 0
    sample_time: float = 1.0
    active_flag: str | None = None

    @property
    def active_samples(self) -> int:
        return sum(b - a for a, b in self.active)

    @property
    def can_answer(self) -> bool:
        return self.audited is not None

    @property
    def whole_log(self) -> bool:
        """Nothing was excluded: the audit reads the log as it is."""
        return not self.excluded

    def counts(self) -> dict[Kind, int]:
        """Samples excluded, by kind."""
        out: dict[Kind, int] = dict.fromkeys(KINDS, 0)
        for e in self.excluded:
            out[e.kind] += e.samples
        return out

    @property
    def reason(self) -> str | None:
        """Why the log cannot answer (``None`` when it can)."""
        if self.audited is not None:
            return None
        c = self.counts()
        what = ", ".join(f"{n} {k}" for k, n in c.items() if n) or "none excluded"
        longest = max((b - a for a, b in self.active), default=0)
        need = required_samples(self.samples, self.min_active)
        return (
            f"the loop follows the model in too little of the log: its longest active "
            f"segment holds {longest} of {self.samples} samples ({what}), fewer than the "
            f"{need} an audit needs"
        )

    def to_json(self) -> dict[str, Any]:
        """The ``segments`` object of docs/json.md (times in seconds from sample 0)."""
        sample_time = self.sample_time

        def run(a: int, b: int) -> dict[str, Any]:
            return {
                "start": a,
                "stop": b,
                "start_s": a * sample_time,
                "end_s": (b - 1) * sample_time,
            }

        return {
            "t0_ns": self.t0_ns,
            "sample_time": self.sample_time,
            "active_flag": self.active_flag,
            "samples": self.samples,
            "active_samples": self.active_samples,
            "active_fraction": self.active_samples / self.samples if self.samples else 0.0,
            "excluded_samples": self.counts(),
            "excluded": [
                {"kind": e.kind, **run(e.start, e.stop), "channels": list(e.channels)}
                for e in self.excluded
            ],
            "active": [run(a, b) for a, b in self.active],
            "audited": None if self.audited is None else run(*self.audited),
            "min_active": self.min_active,
            "limits_from": self.limits_from,
            "can_answer": self.can_answer,
            "reason": self.reason,
        }


def required_samples(samples: int, min_active: float) -> int:
    """The fewest samples of the audited segment: :data:`MIN_SEGMENT_SAMPLES` and
    ``min_active`` of the log, whichever is more."""
    return max(MIN_SEGMENT_SAMPLES, int(np.ceil(min_active * samples - 1e-9)))


def find_segments(
    samples: int,
    u: npt.ArrayLike | None = None,
    active: npt.ArrayLike | None = None,
    *,
    lower: npt.ArrayLike | None = None,
    upper: npt.ArrayLike | None = None,
    min_run: int = MIN_RUN,
    min_active: float = MIN_ACTIVE_FRACTION,
) -> Segmentation:
    """Mark the samples where the loop is not the model (module docstring) and choose the
    run to audit.

    Parameters
    ----------
    samples
        Grid points of the log.
    u
        ``(samples, n_u)`` logged actuator, NaN where absent (a NaN sample is neither
        constant nor at a limit, and breaks a constant run), or ``None``.
    active
        ``(samples,)`` booleans: the controller runs at the sample, or ``None`` (always).
    lower, upper
        ``(n_u,)`` actuator limits (a non-finite entry: no limit on that side), or ``None``
        to detect limits as constant extremes.
    min_run
        Consecutive unchanged samples that make a ``constant`` (or detected ``saturated``)
        run.
    min_active
        Least fraction of the log, in ``[0, 1]``, the audited run must hold.
    """
    if not 0.0 <= min_active <= 1.0:
        raise ModelError(f"must be a fraction in [0, 1], got {min_active}", parameter="min_active")
    if min_run < 2:
        raise ModelError(f"must be at least 2, got {min_run}", parameter="min_run")
    inactive: list[tuple[int, int]] = []
    if active is not None:
        act = np.asarray(active, dtype=bool).reshape(-1)
        if act.shape != (samples,):
            raise ModelError(f"active has {act.shape[0]} samples, the log {samples}")
        inactive = true_runs(~act)
    limits_from: Literal["model", "detected", "none"] = "none"
    at_runs: list[list[tuple[int, int]]] = []
    held_runs: list[list[tuple[int, int]]] = []
    if u is not None:
        U = np.asarray(u, dtype=np.float64)
        if U.ndim == 1:
            U = U.reshape(-1, 1)
        if U.shape[0] != samples:
            raise ModelError(f"u has {U.shape[0]} samples, the log {samples}")
        lo = _limit(lower, U.shape[1], -np.inf, "lower")
        hi = _limit(upper, U.shape[1], np.inf, "upper")
        limits_from = "model" if lower is not None or upper is not None else "detected"
        for j in range(U.shape[1]):
            col = U[:, j]
            finite = np.isfinite(col)
            scale = float(np.max(np.abs(col[finite]))) if finite.any() else 0.0
            tol = EQUAL_RTOL * max(scale, 1.0)
            held = _held_runs(col, tol, min_run)
            at_limit = finite & ((col <= lo[j] + tol) | (col >= hi[j] - tol))
            if not (np.isfinite(lo[j]) or np.isfinite(hi[j])) and finite.any():
                cmin, cmax = float(col[finite].min()), float(col[finite].max())
                if cmax - cmin > tol:  # a channel constant over the whole log is not pinned
                    extreme = finite & ((col <= cmin + tol) | (col >= cmax - tol))
                    at_limit |= held & extreme
            at_runs.append(true_runs(at_limit))
            held_runs.append(true_runs(held))
    return segmentation(
        samples, inactive, at_runs, held_runs, min_active=min_active, limits_from=limits_from
    )


def segmentation(
    samples: int,
    inactive: list[tuple[int, int]],
    at_limit: list[list[tuple[int, int]]],
    held: list[list[tuple[int, int]]],
    *,
    min_active: float = MIN_ACTIVE_FRACTION,
    limits_from: Literal["model", "detected", "none"] = "none",
) -> Segmentation:
    """The :class:`Segmentation` of a log given as runs ``(start, stop)``: where the flag
    says inactive, and per channel of ``u`` where it is at a limit and where it is held.

    A sample takes the first kind that applies (module docstring): ``inactive``, then
    ``saturated`` (at a limit in some channel), then ``constant`` (held, and not at a
    limit, in some channel). The runs are combined on the coarse grid of their ends, so
    the cost is that of the runs, not of the samples.
    """
    if not 0.0 <= min_active <= 1.0:
        raise ModelError(f"must be a fraction in [0, 1], got {min_active}", parameter="min_active")
    runs = [inactive, *at_limit, *held]
    ends = [0, samples] + [e for rr in runs for r in rr for e in r]
    points = np.unique(np.asarray(ends, dtype=np.int64))
    cells = points.size - 1  # cell i holds the samples points[i] .. points[i + 1] - 1

    def covered(rr: list[tuple[int, int]]) -> BoolArray:
        count = np.zeros(cells + 1, dtype=np.int64)
        if rr:
            a = np.searchsorted(points, [r[0] for r in rr])
            b = np.searchsorted(points, [r[1] for r in rr])
            np.add.at(count, a, 1)
            np.add.at(count, b, -1)
        out: BoolArray = np.cumsum(count)[:cells] > 0
        return out

    kind = np.full(cells, -1, dtype=np.int8)  # index into KINDS, -1: the model's
    kind[covered(inactive)] = 0
    per_channel: dict[int, list[BoolArray]] = {1: [], 2: []}
    for at, hold in zip(at_limit, held, strict=True):
        at_cells = covered(at)
        per_channel[1].append(at_cells)
        per_channel[2].append(covered(hold) & ~at_cells)
    for code in (1, 2):
        for mask in per_channel[code]:
            kind[mask & (kind == -1)] = code
    excluded: list[Excluded] = []
    for code, name in enumerate(KINDS):
        for a, b in true_runs(kind == code):
            chans: tuple[int, ...] = ()
            if code in per_channel:
                chans = tuple(j for j, m in enumerate(per_channel[code]) if m[a:b].any())
            excluded.append(Excluded(name, int(points[a]), int(points[b]), chans))
    excluded.sort(key=lambda e: e.start)
    active_runs = tuple((int(points[a]), int(points[b])) for a, b in true_runs(kind == -1))
    longest = max(active_runs, key=lambda r: (r[1] - r[0], -r[0]), default=None)
    audited = None
    if not excluded:  # the loop is the model throughout: how long a log is is not ours to judge
        audited = (0, samples)
    elif longest is not None and longest[1] - longest[0] >= required_samples(samples, min_active):
        audited = longest
    return Segmentation(
        samples, tuple(excluded), active_runs, audited, float(min_active), limits_from
    )


def _limit(value: npt.ArrayLike | None, n: int, default: float, name: str) -> Any:
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ModelError(f"actuator_limits.{name}: has {arr.shape[0]} entries, u has {n}")
    return np.where(np.isnan(arr), default, arr)


def _held_runs(col: Any, tol: float, min_run: int) -> BoolArray:
    """Samples in a run of at least ``min_run`` consecutive finite values within ``tol``
    of their predecessor."""
    n = col.shape[0]
    same = np.zeros(n, dtype=bool)  # same[k]: col[k] continues the run of col[k-1]
    if n > 1:
        with np.errstate(invalid="ignore"):
            same[1:] = np.abs(np.diff(col)) <= tol
    out = np.zeros(n, dtype=bool)
    # a run starts where `same` is false; its length is the distance to the next start
    starts = np.flatnonzero(~same)
    stops = np.append(starts[1:], n)
    for a, b in zip(starts, stops, strict=True):
        if b - a >= min_run and np.isfinite(col[a]):
            out[a:b] = True
    return out


def true_runs(mask: BoolArray) -> list[tuple[int, int]]:
    """The maximal runs ``(start, stop)`` of true entries."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return [
        (int(a), int(b))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
    ]


#: Runs of one channel a :class:`SegmentScan` keeps; a log with more is left to
#: :func:`find_segments` (its caller reads the arrays).
MAX_RUNS = 1 << 16


class _ChannelScan:
    """One channel of ``u`` for :class:`SegmentScan`: its held runs with their smallest
    and largest values, its runs at a limit, its extremes, and the witnesses that the
    tolerance of the whole log would have decided no sample otherwise."""

    def __init__(self, lower: float, upper: float, min_run: int) -> None:
        self.lower, self.upper, self.min_run = lower, upper, min_run
        self.limited = bool(np.isfinite(lower) or np.isfinite(upper))
        self.scale = 0.0
        self.cmin, self.cmax = np.inf, -np.inf
        self.prev = np.nan  # the last sample of the previous block
        self.rows = 0
        self.open: list[float] | None = None  # [start, vmin, vmax] of the run not yet ended
        self.held: list[tuple[int, int, float, float]] = []
        self.at_open: int | None = None
        self.at: list[tuple[int, int]] = []
        #: Smallest step that broke a run, and smallest distance of a sample not at a
        #: limit to one: at or below the whole log's tolerance, a sample was misjudged.
        self.min_break = np.inf
        self.min_gap = np.inf

    def tol(self) -> float:
        return EQUAL_RTOL * max(self.scale, 1.0)

    def add(self, col: Any) -> None:
        k0, b = self.rows, col.shape[0]
        finite = np.isfinite(col)
        if finite.any():
            fc = col[finite]
            self.scale = max(self.scale, float(np.max(np.abs(fc))))
            self.cmin = min(self.cmin, float(fc.min()))
            self.cmax = max(self.cmax, float(fc.max()))
        # the tolerance so far is at most the whole log's: a step within it is within that
        tol = self.tol()
        step = np.empty(b)
        step[0] = abs(col[0] - self.prev)
        step[1:] = np.abs(np.diff(col))
        with np.errstate(invalid="ignore"):
            same = step <= tol
        if k0 == 0:
            same[0] = False
        broke = ~same & np.isfinite(step)
        if broke.any():
            self.min_break = min(self.min_break, float(step[broke].min()))
        starts = np.flatnonzero(~same)
        if starts.size == 0:
            self._extend(col)
        else:
            s0 = int(starts[0])
            if self.open is not None:
                self._extend(col[:s0])
                self._close(k0 + s0)
            # the runs begun and ended in the block; only the long ones are kept
            for i in np.flatnonzero(np.diff(starts) >= self.min_run):
                a, e = int(starts[i]), int(starts[i + 1])
                seg = col[a:e]
                self._keep(k0 + a, k0 + e, float(seg.min()), float(seg.max()))
            last = int(starts[-1])
            self.open = [float(k0 + last), np.inf, -np.inf]
            self._extend(col[last:])
        if self.limited:
            self._limits(col, finite, tol, k0)
        self.prev = float(col[-1])
        self.rows = k0 + b

    def _extend(self, seg: Any) -> None:
        if self.open is not None and seg.size:
            self.open[1] = min(self.open[1], float(seg.min()))
            self.open[2] = max(self.open[2], float(seg.max()))

    def _close(self, stop: int) -> None:
        assert self.open is not None
        start, vmin, vmax = self.open
        if stop - int(start) >= self.min_run:
            self._keep(int(start), stop, vmin, vmax)
        self.open = None

    def _keep(self, start: int, stop: int, vmin: float, vmax: float) -> None:
        if len(self.held) <= MAX_RUNS:
            self.held.append((start, stop, vmin, vmax))

    def _limits(self, col: Any, finite: Any, tol: float, k0: int) -> None:
        with np.errstate(invalid="ignore"):
            at = finite & ((col <= self.lower + tol) | (col >= self.upper - tol))
            gap = np.minimum(col - self.lower, self.upper - col)[finite & ~at]
        if gap.size:
            self.min_gap = min(self.min_gap, float(gap.min()))
        runs = [(k0 + a, k0 + b) for a, b in true_runs(at)]
        if self.at_open is not None:
            if runs and runs[0][0] == k0:
                runs[0] = (self.at_open, runs[0][1])
            else:
                runs.insert(0, (self.at_open, k0))
            self.at_open = None
        if runs and runs[-1][1] == k0 + col.shape[0]:
            self.at_open = runs.pop()[0]
        if len(self.at) <= MAX_RUNS:
            self.at.extend(runs)

    def result(self) -> tuple[list[tuple[int, int]], list[tuple[int, int]]] | None:
        """The channel's runs at a limit and held, or ``None`` when the streamed tolerances
        may have judged a sample otherwise than the whole log's (or too many runs)."""
        if self.open is not None:
            self._close(self.rows)
        if self.at_open is not None:
            self.at.append((self.at_open, self.rows))
            self.at_open = None
        tol = self.tol()
        if self.min_break <= tol or self.min_gap <= tol:
            return None
        if len(self.held) > MAX_RUNS or len(self.at) > MAX_RUNS:
            return None
        held = [(a, b) for a, b, _, _ in self.held]
        if self.limited or not self.cmax - self.cmin > tol:
            return list(self.at), held
        at: list[tuple[int, int]] = []
        for a, b, vmin, vmax in self.held:  # a detected limit: a held run at an extreme
            if vmin >= self.cmax - tol or vmax <= self.cmin + tol:
                at.append((a, b))
            elif not (vmax < self.cmax - tol and vmin > self.cmin + tol):
                return None  # partly at an extreme
        return at, held


class SegmentScan:
    """:func:`find_segments` of ``u`` fed block by block, in memory bounded by the runs.

    Each block of ``u`` (rows in order, any size) updates, per channel, the running
    largest absolute value, minimum and maximum, the runs held within the tolerance so
    far (:data:`EQUAL_RTOL` of the running scale, never more than the whole log's) with
    their smallest and largest values, and the runs at a model limit. At the end the held
    runs at the channel's extremes are the detected limits. The tolerance of
    :func:`find_segments` is that of the whole log, known only at the end; the scan keeps
    the smallest step that broke a run and the smallest distance of a sample from a limit
    it did not reach, and :meth:`result` is ``None`` (ask :func:`find_segments`) when
    either is within the whole log's tolerance, i.e. when a sample may have been judged
    otherwise, and when a channel has more than :data:`MAX_RUNS` runs.

    Parameters
    ----------
    n_u
        Columns of ``u``.
    lower, upper
        As :func:`find_segments`'s.
    min_run
        As :func:`find_segments`'s.
    """

    def __init__(
        self,
        n_u: int,
        *,
        lower: npt.ArrayLike | None = None,
        upper: npt.ArrayLike | None = None,
        min_run: int = MIN_RUN,
    ) -> None:
        if min_run < 2:
            raise ModelError(f"must be at least 2, got {min_run}", parameter="min_run")
        lo = _limit(lower, n_u, -np.inf, "lower")
        hi = _limit(upper, n_u, np.inf, "upper")
        self.n_u = n_u
        self.limits_from: Literal["model", "detected"] = (
            "model" if lower is not None or upper is not None else "detected"
        )
        self.channels = [_ChannelScan(float(lo[j]), float(hi[j]), min_run) for j in range(n_u)]
        self.rows = 0

    def add(self, u: npt.ArrayLike) -> None:
        """The next rows of ``u`` (``(rows, n_u)``, NaN where absent)."""
        U = np.asarray(u, dtype=np.float64)
        if U.ndim == 1:
            U = U.reshape(-1, 1)
        if U.shape[1] != self.n_u:
            raise ModelError(f"u has {U.shape[1]} columns, the scan {self.n_u}")
        if U.shape[0] == 0:
            return
        for j, ch in enumerate(self.channels):
            ch.add(U[:, j])
        self.rows += U.shape[0]

    def result(
        self,
        inactive: list[tuple[int, int]] | None = None,
        *,
        min_active: float = MIN_ACTIVE_FRACTION,
    ) -> Segmentation | None:
        """:func:`find_segments` of the rows added, with the ``inactive`` runs of an
        activity flag; ``None`` when only the whole arrays can tell (class docstring)."""
        at_runs, held_runs = [], []
        for ch in self.channels:
            got = ch.result()
            if got is None:
                return None
            at_runs.append(got[0])
            held_runs.append(got[1])
        return segmentation(
            self.rows,
            inactive or [],
            at_runs,
            held_runs,
            min_active=min_active,
            limits_from=self.limits_from,
        )
