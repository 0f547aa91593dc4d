"""The audit of a log as it streams past: estimators stepped, statistics and traces kept.

:class:`Analyser` is fed the rows of a log on its grid (``y``, and ``xc``/``u`` when
logged) in order, in blocks of any size (:meth:`Analyser.add`). Each block is replayed
through every estimator's stepper (:mod:`confaudit.maths.estimators.steppers`), whose
state carries over to the next block; of the outputs it keeps only what the audit's
results need: the accumulators of :mod:`confaudit.maths.blockstats` (the tail of
``final_error_rms``, the observed leak time, the NIS sums, the controller equation),
the first samples for ``--cross-check``, and the decimated traces of
:mod:`confaudit.maths.decimate` that the report and the ``.rrd`` draw. Memory is fixed
by the number of buckets, not by the length of the log, and the numbers do not depend
on how the log was cut into blocks, so the streaming audit of a file and the in-memory
audit of the same arrays (:func:`confaudit.audit.core.audit`, one block) agree to the
last bit. With ``keep_traces`` the whole per-sample traces are kept as well (the Python
API and the demo's figures want them; then the audit must come in one block).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from confaudit._jit import kernel
from confaudit._validate import BoolArray, FloatArray, finite_rows
from confaudit.errors import ModelError
from confaudit.maths.access import Access
from confaudit.maths.blockstats import (
    ControllerResidual,
    ErrorSummary,
    Growth,
    LeakTime,
    MeanOf,
    MeanSquare,
    TailFit,
    TailSummary,
    actuator_rows,
    band_rows,
    error_rows,
    first_nonfinite_row,
    norm_rows,
)
from confaudit.maths.decimate import (
    Decimated,
    Decimator,
    linear_edges,
    log_edges,
)
from confaudit.maths.estimators.crosscheck import CrossCheck, cross_check
from confaudit.maths.estimators.registry import KALMAN, REPLICA, EstimatorName
from confaudit.maths.estimators.replay import EstimatorTrace, make_steppers, trace_of
from confaudit.maths.estimators.steppers import (
    BlockOutputs,
    PredictorStepper,
    Stepper,
    controller_offset,
)
from confaudit.maths.estimators.tapped import TappedStepper, tapped_trace
from confaudit.maths.findings import (
    ActuatorReplay,
    Consistency,
    controller_consistency,
    nis_test,
    tail_slice,
    with_actuator_replay,
)
from confaudit.maths.theory import TheoryResult
from confaudit.model._display import compact_repr
from confaudit.model.records import Model

#: Bins of the report's logarithmic time axis (its norm panel).
LOG_BINS = 1200
#: Points of the running mean NIS drawn in the report's consistency figure.
NIS_POINTS = 600


@dataclass(frozen=True)
class AnalysisOptions:
    """What the analyser needs from :class:`confaudit.audit.core.AuditOptions`."""

    estimators: tuple[EstimatorName, ...]
    tail_fraction: float = 0.1
    cross_check: int | None = None
    #: The attacker of the ``kalman`` entry (``None``: the paper's).
    access: Access | None = None


@dataclass(frozen=True, eq=False)
class EstimatorAnalysis:
    """What an estimator's replay gave (before it is dressed as an ``EstimatorFinding``)."""

    name: EstimatorName
    predictor: bool
    summary: ErrorSummary
    actuator_summary: ErrorSummary | None
    observed_leak_time: int | None
    diverged_at: int | None
    converged_at: int | None
    mean_nis: float | None
    final_covariance: FloatArray | None
    series: dict[str, Decimated]
    trace: EstimatorTrace | None = None
    error: FloatArray | None = None
    actuator_error: FloatArray | None = None
    band: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class AuditSeries:
    """The decimated traces of an audit (what the report and the ``.rrd`` draw).

    ``log`` holds ``y`` and, when logged, ``xc``; each estimator's entry holds
    ``estimate`` and, as they apply, ``error``, ``error_norm``, ``actuator_error``,
    ``actuator_norm``, ``band``, ``band_norm``, ``innovation`` and ``nis``, over the
    linear buckets, and ``error_norm@log``, ``actuator_norm@log``, ``band_norm@log``
    over the report's logarithmic bins. ``nis_count``/``nis_mean``: the kalman's running
    mean NIS after a few numbers of finite NIS values (for the consistency figure).
    ``xc_mean_square``: ``mean ||xc||^2`` of the log (the size of the state, exact).
    """

    def __repr__(self) -> str:
        return compact_repr(self)

    samples: int
    log: dict[str, Decimated]
    estimators: dict[EstimatorName, dict[str, Decimated]]
    nis_count: FloatArray | None = None
    nis_mean: FloatArray | None = None
    xc_mean_square: float | None = None


@dataclass(frozen=True, eq=False)
class Analysis:
    """Everything the analyser found, for :class:`confaudit.audit.core.AuditResult`."""

    estimators: dict[EstimatorName, EstimatorAnalysis]
    consistency: Consistency
    cross_check: CrossCheck | None
    series: AuditSeries
    xc_mean_square: float | None = None
    #: The estimates were compared with the logged ``xc`` (same state basis).
    compared_xc: bool = False


@kernel()
def _running_nis(
    nis: FloatArray, k0: int, at: Any, out_sum: FloatArray, out_n: Any, state: FloatArray
) -> None:  # pragma: no cover - compiled
    """Running sum and count of the finite NIS, read at the samples ``at`` (sorted)."""
    j = int(state[2])
    for r in range(nis.shape[0]):
        v = nis[r]
        if np.isfinite(v):
            state[0] += v
            state[1] += 1.0
        k = k0 + r
        while j < at.shape[0] and at[j] == k:
            out_sum[j] = state[0]
            out_n[j] = state[1]
            j += 1
    state[2] = j


#: Sees the rows of every series the analyser decimates: ``(owner, series, rows, k0)``
#: (``owner``: ``log`` or an estimator), e.g. to record them at full detail.
Tap = Callable[[str, str, FloatArray, int], None]


def _workers(jobs: int) -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no sched_getaffinity on this platform
        cores = os.cpu_count() or 1
    return max(1, min(jobs, cores))


def _steppers(
    model: Model, theory: TheoryResult, options: AnalysisOptions
) -> dict[EstimatorName, Stepper]:
    """The steppers of the estimators; under an attacker other than the paper's, the
    ``kalman`` entry is its optimal estimator on the tapped channels."""
    a = options.access
    names = options.estimators
    if a is None or a.is_paper(model.controller.n_y) or KALMAN not in names:
        return make_steppers(model, names, closed=theory.closed)
    out: dict[EstimatorName, Stepper] = {KALMAN: TappedStepper(model, a, closed=theory.closed)}
    rest = tuple(n for n in names if n != KALMAN)
    if rest:
        out.update(make_steppers(model, rest, closed=theory.closed))
    return out


def _finite_dof(nis: FloatArray, dof: FloatArray) -> int:
    """Degrees of freedom of the finite NIS values (whole numbers: the sum is exact)."""
    return round(float(np.sum(dof[np.isfinite(nis)])))


class _Carry:
    """The input rows a delayed stepper's outputs still need (at most its delay)."""

    def __init__(self) -> None:
        self.start = 0
        self.parts: tuple[Any, ...] | None = None

    def align(self, out_k0: int, n: int, k0: int, *rows: Any) -> tuple[Any, ...]:
        """The rows ``out_k0 .. out_k0 + n - 1`` of each input (``None`` stays ``None``),
        given the block's rows from ``k0``; keeps those the next outputs need."""
        if self.parts is None:
            joined, start = rows, k0
        else:
            joined = tuple(
                None if r is None else np.concatenate([c, r])
                for c, r in zip(self.parts, rows, strict=True)
            )
            start = self.start
        lo = out_k0 - start
        aligned = tuple(None if r is None else r[lo : lo + n] for r in joined)
        keep = out_k0 + n - start
        self.parts = tuple(None if r is None else r[keep:].copy() for r in joined)
        self.start = out_k0 + n
        return aligned


class _Traces:
    """The decimators of one estimator (or of the log), by entity name."""

    def __init__(
        self, owner: str, edges: Any, log_edges_: Any, tap: Tap | None, enabled: bool = True
    ) -> None:
        self.owner, self.tap, self.enabled = owner, tap, enabled
        self.edges, self.log_edges = edges, log_edges_
        self.by_name: dict[str, Decimator] = {}

    @property
    def wanted(self) -> bool:
        """Whether anything takes the series (the decimators, or the tap)."""
        return self.enabled or self.tap is not None

    def add(self, name: str, values: FloatArray, k0: int, *, log_axis: bool = False) -> None:
        v = values if values.ndim == 2 else values.reshape(-1, 1)
        if self.tap is not None:
            self.tap(self.owner, name, v, k0)
        if not self.enabled:
            return
        if name not in self.by_name:
            self.by_name[name] = Decimator(v.shape[1], self.edges)
        self.by_name[name].add(v, k0)
        if log_axis:
            key = f"{name}@log"
            if key not in self.by_name:
                self.by_name[key] = Decimator(v.shape[1], self.log_edges, changes=0)
            self.by_name[key].add(v, k0)

    def result(self) -> dict[str, Decimated]:
        return {name: d.result() for name, d in self.by_name.items()}


@dataclass
class _Estimator:
    """Per estimator: its stepper and accumulators."""

    stepper: Stepper
    traces: _Traces
    tail: TailSummary | None
    leak: LeakTime | None
    actuator_tail: TailSummary | None
    nis: MeanOf | None
    diverged_at: int | None = None
    #: The fit in % of the replayed ``u`` over the tail (the replica's, for consistency).
    actuator_fit: TailFit | None = None
    #: Watches the error outgrow its signal (:class:`confaudit.maths.blockstats.Growth`).
    growth: Growth = field(default_factory=Growth)
    #: Degrees of freedom of the finite NIS so far (a stepper whose rows per NIS vary).
    dof: int = 0
    #: The last input rows of a delayed stepper, for the outputs still to come.
    carry: _Carry | None = None
    kept: list[BlockOutputs] = field(default_factory=list)
    kept_error: list[FloatArray] = field(default_factory=list)
    kept_actuator: list[FloatArray] = field(default_factory=list)


class Analyser:
    """One audit, fed block by block (see module docstring).

    Parameters
    ----------
    model, theory
        The model audited and its verdict (``theory.closed`` the closed loop).
    options
        Estimators to run, the tail fraction, the samples to cross-check.
    samples
        Rows the log will have in all (the grid of the window audited).
    has_xc, has_u
        Whether ``xc`` and ``u`` will be given.
    keep_traces
        Keep every per-sample output (see module docstring).
    tap
        Called with the rows of every decimated series as they come (:data:`Tap`).
    decimate
        Keep the decimated traces (``False``: an audit whose JSON is all that is wanted;
        its :class:`AuditSeries` is then empty and no plot can be drawn from it).
    """

    def __init__(
        self,
        model: Model,
        theory: TheoryResult,
        options: AnalysisOptions,
        *,
        samples: int,
        has_xc: bool,
        has_u: bool,
        keep_traces: bool = False,
        tap: Tap | None = None,
        decimate: bool = True,
    ) -> None:
        self.model, self.theory, self.options = model, theory, options
        self.samples = samples
        self.has_xc, self.has_u = has_xc, has_u
        self.keep_traces = keep_traces
        c = model.controller
        self.y0 = controller_offset(c)
        self.edges = linear_edges(samples)
        self.log_edges = log_edges(samples, LOG_BINS)
        self.steppers = _steppers(model, theory, options)
        # an identified realization's state is the logged xc only up to a change of basis
        self.compare = has_xc and c.state_basis == "model"
        tail_start = tail_slice(samples, options.tail_fraction).start
        prior = theory.prior_trace
        threshold = None if prior is None else theory.options.epsilon * prior
        self.actuator = not self.compare and has_u and c.C is not None and c.D is not None
        # with xc compared, the replica still replays u: the controller equation tests the
        # state update, the replay the output equation u = Cc xc + Dc y as well
        self.replay_u = self.compare and has_u and c.C is not None and c.D is not None
        self.per: dict[EstimatorName, _Estimator] = {}
        for name, stepper in self.steppers.items():
            self.per[name] = _Estimator(
                stepper=stepper,
                traces=_Traces(name, self.edges, self.log_edges, tap, decimate),
                tail=TailSummary(tail_start) if self.compare else None,
                leak=LeakTime(threshold) if self.compare else None,
                actuator_tail=TailSummary(tail_start)
                if self.actuator or (self.replay_u and name == REPLICA)
                else None,
                nis=MeanOf() if stepper.predictor else None,
                carry=_Carry() if stepper.delay else None,
                actuator_fit=TailFit(tail_start, c.n_u or 0)
                if (self.actuator or self.replay_u) and name == REPLICA
                else None,
            )
        self.log_traces = _Traces("log", self.edges, self.log_edges, tap, decimate)
        self.xc_square = MeanSquare() if has_xc else None
        kalman = KALMAN in self.steppers
        self.controller = (
            ControllerResidual(np.array(c.A), np.array(c.B), self.y0)
            if not kalman and self.compare
            else None
        )
        self.nis_at = (
            np.unique(np.geomspace(1, samples, NIS_POINTS).round().astype(np.int64)) - 1
            if kalman and samples > 0
            else None
        )
        self.nis_sum = np.zeros(0 if self.nis_at is None else self.nis_at.size)
        self.nis_n = np.zeros_like(self.nis_sum)
        self.nis_state = np.zeros(3)
        self.check_rows = 0
        if options.cross_check is not None:
            self._check_cross_check(options.cross_check)
            self.check_rows = min(options.cross_check, samples)
        self.check_y: list[FloatArray] = []
        self.check_miss: list[BoolArray] = []
        self.check_z: list[FloatArray] = []
        self.kept_miss: BoolArray = np.zeros(0, np.bool_)
        self.rows = 0
        self.pool = ThreadPoolExecutor(max_workers=_workers(len(self.per)))

    def _check_cross_check(self, samples: int) -> None:
        if isinstance(self.steppers.get(KALMAN), TappedStepper):
            raise ModelError(
                "the filterpy cross-check replays the paper's attacker (every sensor, the "
                "predictor); the tapped estimator is tested against filterpy in the test suite",
                parameter="cross_check",
            )
        if (
            not isinstance(self.steppers.get(KALMAN), PredictorStepper)
            or self.theory.closed is None
        ):
            raise ModelError(
                "the cross-check replays the kalman estimator, which needs the plant model "
                "and a stable closed loop",
                parameter="cross_check",
            )
        if samples < 1:
            raise ModelError(f"must be at least 1 sample, got {samples}", parameter="cross_check")

    # -- rows ---------------------------------------------------------------------------------

    def add(self, y: FloatArray, xc: FloatArray | None, u: FloatArray | None) -> None:
        """The next rows of the log: ``y`` (NaN rows: missing samples), ``xc``, ``u``."""
        k0 = self.rows
        b = y.shape[0]
        if b == 0:
            return
        if k0 + b > self.samples:
            raise ValueError(f"rows {k0}..{k0 + b - 1} beyond the {self.samples} announced")
        y = np.array(y, dtype=np.float64, order="C")  # writable and contiguous: one numba type
        miss: BoolArray = ~finite_rows(y)
        if self.keep_traces:
            if k0:
                raise ValueError("an audit that keeps its traces comes in one block")
            self.kept_miss = miss
        self.log_traces.add("y", y, k0)
        if xc is not None:
            xc = np.ascontiguousarray(xc, dtype=np.float64)
            self.log_traces.add("xc", xc, k0)
            assert self.xc_square is not None
            self.xc_square.add(xc)
            if self.controller is not None:
                self.controller.add(y, xc)
        if u is not None:
            u = np.ascontiguousarray(u, dtype=np.float64)
        reuse = not self.keep_traces
        last = k0 + b == self.samples
        xc_ = xc if self.compare else None

        def one(name: EstimatorName, est: _Estimator) -> None:
            out = est.stepper.step(y, miss, reuse=reuse, u=u, last=last)
            if est.carry is None:
                self._estimator(name, est, out, y, xc_, u, miss)
                return
            # a delayed stepper's outputs begin before this block: their rows of the inputs
            yy, xx, uu, mm = est.carry.align(out.k0, out.rows, k0, y, xc_, u, miss)
            if out.rows:
                assert yy is not None and mm is not None
                self._estimator(name, est, out, yy, xx, uu, mm)

        # the estimators are independent: side by side (their kernels release the GIL)
        jobs = [self.pool.submit(one, name, est) for name, est in self.per.items()]
        for job in jobs:
            job.result()
        self.rows += b

    def _estimator(
        self,
        name: EstimatorName,
        est: _Estimator,
        out: BlockOutputs,
        y: FloatArray,
        xc: FloatArray | None,
        u: FloatArray | None,
        miss: BoolArray,
    ) -> None:
        k0, tr = out.k0, est.traces
        # the growth test may find a row before the first non-finite one of this block
        fresh = est.diverged_at is None
        if fresh:
            bad = first_nonfinite_row(out.z if out.z is not None else out.xc_hat)
            if bad >= 0:
                est.diverged_at = k0 + bad
        xc_hat = out.xc_hat
        b = xc_hat.shape[0]
        # past the overflow the estimate is meaningless: its error is infinite, not unknown
        inf_from = b if est.diverged_at is None else max(0, est.diverged_at - k0)
        tr.add("estimate", xc_hat, k0)
        if xc is not None:
            e, sq, norm = np.empty(xc.shape), np.empty(b), np.empty(b)
            error_rows(xc, xc_hat, inf_from, e, sq, norm)
            if fresh:
                ref = np.empty(b)
                norm_rows(xc, ref)
                grown = est.growth.add(norm, ref)
                if 0 <= grown < inf_from:
                    est.diverged_at, inf_from = k0 + grown, grown
                    error_rows(xc, xc_hat, inf_from, e, sq, norm)
            assert est.tail is not None and est.leak is not None
            est.tail.add(e, xc, k0)
            est.leak.add(sq, k0)
            tr.add("error", e, k0)
            tr.add("error_norm", norm, k0, log_axis=True)
            if self.keep_traces:
                est.kept_error.append(e)
        # through u: the errors themselves (no xc), or the replica's replay beside them
        replay = xc is not None and est.actuator_tail is not None
        if u is not None and (replay or (xc is None and self.actuator)):
            c = self.model.controller
            assert c.C is not None and c.D is not None and est.actuator_tail is not None
            hat = np.array(xc_hat)
            hat[inf_from:] = np.inf
            act, norm = np.empty(u.shape), np.empty(b)
            C, D = np.array(c.C), np.array(c.D)
            actuator_rows(C, D, self.y0, y, u, hat, act)
            norm_rows(act, norm)
            if replay:  # the state's error traced and tested for growth above
                est.actuator_tail.add(act, u, k0)
                if est.actuator_fit is not None:
                    est.actuator_fit.add(act, u, k0)
            else:
                if fresh:
                    ref = np.empty(b)
                    norm_rows(u, ref)
                    grown = est.growth.add(norm, ref)
                    if 0 <= grown < inf_from:
                        est.diverged_at = k0 + grown
                        hat[grown:] = np.inf
                        actuator_rows(C, D, self.y0, y, u, hat, act)
                        norm_rows(act, norm)
                est.actuator_tail.add(act, u, k0)
                if est.actuator_fit is not None:
                    est.actuator_fit.add(act, u, k0)
                tr.add("actuator_error", act, k0)
                tr.add("actuator_norm", norm, k0, log_axis=True)
                if self.keep_traces:
                    est.kept_actuator.append(act)
        if out.nis is not None:
            assert est.nis is not None and out.sigma_c_diag is not None
            assert out.innovation is not None and out.z is not None
            est.nis.add(out.nis)
            if out.dof is not None:
                est.dof += _finite_dof(out.nis, out.dof)
            if tr.wanted:
                band, band_norm = np.empty(out.sigma_c_diag.shape), np.empty(b)
                band_rows(np.ascontiguousarray(out.sigma_c_diag), band, band_norm)
                tr.add("band", band, k0)
                tr.add("band_norm", band_norm, k0, log_axis=True)
                tr.add("innovation", out.innovation, k0)
                tr.add("nis", out.nis, k0)
            if name == KALMAN:
                if self.nis_at is not None:
                    _running_nis(out.nis, k0, self.nis_at, self.nis_sum, self.nis_n, self.nis_state)
                if k0 < self.check_rows:
                    take = min(self.check_rows - k0, y.shape[0])
                    n_x = out.z.shape[1] - out.xc_hat.shape[1]
                    self.check_y.append(y[:take].copy())
                    self.check_miss.append(miss[:take].copy())
                    self.check_z.append(np.hstack([out.z[:take, :n_x], out.xc_hat[:take]]))
        if self.keep_traces:
            est.kept.append(out)

    # -- end ------------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the estimators' threads (also done by :meth:`finish`)."""
        self.pool.shutdown(wait=True)

    def finish(self) -> Analysis:
        """The results; every announced row must have been added."""
        self.close()
        if self.rows != self.samples:
            raise ValueError(f"{self.rows} rows added of the {self.samples} announced")
        th = self.theory
        xc_ms = None if self.xc_square is None else self.xc_square.mean()
        prior = th.prior_trace if th.prior_trace is not None else xc_ms
        out: dict[EstimatorName, EstimatorAnalysis] = {}
        for name, est in self.per.items():
            out[name] = self._finding(name, est, prior)
        return Analysis(
            estimators=out,
            consistency=self._consistency(),
            cross_check=self._cross(),
            series=AuditSeries(
                samples=self.samples,
                log=self.log_traces.result(),
                estimators={name: e.series for name, e in out.items()},
                nis_count=None if self.nis_at is None else self.nis_n[self.nis_n > 0],
                nis_mean=None
                if self.nis_at is None
                else (self.nis_sum / np.maximum(self.nis_n, 1))[self.nis_n > 0],
                xc_mean_square=xc_ms,
            ),
            xc_mean_square=xc_ms,
            compared_xc=self.compare,
        )

    def _finding(
        self, name: EstimatorName, est: _Estimator, prior: float | None
    ) -> EstimatorAnalysis:
        s = est.stepper
        predictor = s.predictor
        stepped = s if isinstance(s, PredictorStepper | TappedStepper) else None
        observed = None
        if est.leak is not None and prior is not None:
            observed = est.leak.result(self.theory.options.epsilon * prior)
        trace: EstimatorTrace | None = None
        error = act = band = None
        if self.keep_traces and est.kept:
            (o,) = est.kept  # one block
            if isinstance(s, TappedStepper):
                trace = tapped_trace(s, o)
            else:
                trace = trace_of(s, o, self.kept_miss)
            if est.diverged_at is not None and (
                trace.diverged_at is None or est.diverged_at < trace.diverged_at
            ):
                # the audit saw the error outgrow the logged signal before any overflow
                trace = replace(trace, diverged_at=est.diverged_at)
            error = est.kept_error[0] if est.kept_error else None
            act = est.kept_actuator[0] if est.kept_actuator else None
            if o.sigma_c_diag is not None:
                diag = np.ascontiguousarray(o.sigma_c_diag)
                band = np.empty(diag.shape)
                band_rows(diag, band, np.empty(diag.shape[0]))
        return EstimatorAnalysis(
            name=name,
            predictor=predictor,
            summary=est.tail.result() if est.tail is not None else ErrorSummary(None, None, 0),
            # beside a compared xc the replay of u is the consistency test's, not an error
            actuator_summary=None
            if est.actuator_tail is None or self.compare
            else est.actuator_tail.result(),
            observed_leak_time=observed,
            diverged_at=est.diverged_at,
            converged_at=None if stepped is None else stepped.converged_at,
            mean_nis=None if est.nis is None else est.nis.mean(),
            final_covariance=None if stepped is None else np.array(stepped.final_covariance),
            series=est.traces.result(),
            trace=trace,
            error=error,
            actuator_error=act,
            band=band,
        )

    def _consistency(self) -> Consistency:
        """The NIS test (with a plant) or the controller equation (with a logged ``xc``),
        joined by the replica's replay of the logged ``u`` when there is one."""
        return with_actuator_replay(self._base_consistency(), self._actuator_replay())

    def _base_consistency(self) -> Consistency:
        kalman = self.per.get(KALMAN)
        if kalman is not None and kalman.nis is not None:
            n = kalman.nis.count
            tapped = isinstance(kalman.stepper, TappedStepper)
            dof = kalman.dof if tapped else n * self.model.controller.n_y
            return nis_test(kalman.nis.total, n, dof)
        if self.controller is not None:
            return controller_consistency(self.controller.result())
        return Consistency("none", None, None, None, None, None, 0)

    def _actuator_replay(self) -> ActuatorReplay | None:
        """The replica's replay of ``u`` over the tail: the controller run on the heard
        ``y`` must reproduce the logged actuator signal (``findings`` module docstring)."""
        replica = self.per.get(REPLICA)
        if replica is None or replica.actuator_tail is None:
            return None
        summary = replica.actuator_tail.result()
        diverged = replica.diverged_at is not None
        if summary.tail_samples == 0 and not diverged:
            return None
        fit = None if replica.actuator_fit is None else replica.actuator_fit.result()
        return ActuatorReplay.judge(
            REPLICA,
            summary,
            float(self.theory.controller_spectral_radius),
            diverged=diverged,
            fit_percent=None if fit is None else tuple(float(v) for v in fit),
        )

    def _cross(self) -> CrossCheck | None:
        if self.options.cross_check is None:
            return None
        assert self.theory.closed is not None
        return cross_check(
            self.theory.closed,
            np.concatenate(self.check_y),
            self.y0,
            np.concatenate(self.check_miss),
            np.concatenate(self.check_z),
        )


def with_band(analysis: Analysis, name: EstimatorName, band: FloatArray) -> Analysis:
    """``analysis`` with estimator ``name``'s band ``sqrt(diag Cov)`` (``N x n_c``, e.g.
    a mismatched attacker's true one instead of its belief) and its decimated traces
    replaced."""
    b = np.ascontiguousarray(band, dtype=np.float64)
    n = b.shape[0]
    est = analysis.estimators[name]
    series = dict(est.series)
    if "band" in series:  # the decimated traces were kept: draw the band given
        norm = np.empty(n)
        norm_rows(b, norm)
        traces = _Traces(name, linear_edges(n), log_edges(n, LOG_BINS), None)
        traces.add("band", b, 0)
        traces.add("band_norm", norm, 0, log_axis=True)
        series.update(traces.result())
    new = replace(est, series=series, band=None if est.band is None else b)
    ests = {**analysis.estimators, name: new}
    s = analysis.series
    return replace(
        analysis,
        estimators=ests,
        series=replace(s, estimators={**s.estimators, name: series}),
    )
