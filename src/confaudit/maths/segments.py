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

No file access: arrays in, a frozen record out.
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
    kind = np.full(samples, -1, dtype=np.int8)  # index into KINDS, -1: the model's
    if active is not None:
        act = np.asarray(active, dtype=bool).reshape(-1)
        if act.shape != (samples,):
            raise ModelError(f"active has {act.shape[0]} samples, the log {samples}")
        kind[~act] = 0
    limits_from: Literal["model", "detected", "none"] = "none"
    per_sample_channels: dict[int, list[BoolArray]] = {1: [], 2: []}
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
            per_sample_channels[1].append(at_limit)
            per_sample_channels[2].append(held & ~at_limit)
        for code in (1, 2):
            for mask in per_sample_channels[code]:
                kind[mask & (kind == -1)] = code
    excluded = tuple(_runs(kind, per_sample_channels))
    free = kind == -1
    active_runs = tuple(_true_runs(free))
    longest = max(active_runs, key=lambda r: (r[1] - r[0], -r[0]), default=None)
    audited = None
    if not excluded:  # the loop is the model throughout: how long a log is is not ours to judge
        audited = (0, samples)
    elif longest is not None and longest[1] - longest[0] >= required_samples(samples, min_active):
        audited = longest
    return Segmentation(samples, excluded, active_runs, audited, float(min_active), limits_from)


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


def _true_runs(mask: BoolArray) -> list[tuple[int, int]]:
    """The maximal runs ``(start, stop)`` of true entries."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return [
        (int(a), int(b))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
    ]


def _runs(kind: Any, per_channel: dict[int, list[BoolArray]]) -> list[Excluded]:
    out: list[Excluded] = []
    for code, name in enumerate(KINDS):
        for a, b in _true_runs(kind == code):
            chans: tuple[int, ...] = ()
            if code in per_channel:
                chans = tuple(j for j, m in enumerate(per_channel[code]) if m[a:b].any())
            out.append(Excluded(name, a, b, chans))
    out.sort(key=lambda e: e.start)
    return out
