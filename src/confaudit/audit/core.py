"""The audit of one log: theory beside what the log shows (issue 4, "Findings").

:func:`audit` combines, for a log already on its sample grid (:class:`LogData`) and a
model: the verdict of :mod:`confaudit.maths.theory`; each applicable estimator of
:mod:`confaudit.maths.estimators.replay` replayed over the log's measurements; its error against the
logged controller state (or seen through the actuator channel); the theoretical band
``+-sqrt(diag Sc(k))``; and the consistency test of model against log
(:mod:`confaudit.maths.findings`). The result is one object that the JSON, Markdown/HTML
and Rerun outputs all render. No files are touched here.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.audit.mismatch import ComputedErrors
from confaudit.errors import ModelError
from confaudit.logs.read import LogData
from confaudit.maths.access import Access, AccessRequest
from confaudit.maths.estimators.crosscheck import CrossCheck, cross_check
from confaudit.maths.estimators.replay import (
    EstimatorName,
    EstimatorTrace,
    PredictorTrace,
    applicable_estimators,
    run_estimators,
)
from confaudit.maths.estimators.tapped import TappedTrace, run_tapped
from confaudit.maths.findings import (
    Consistency,
    ErrorSummary,
    actuator_error,
    controller_equation_consistency,
    error_summary,
    nis_consistency,
)
from confaudit.maths.stronger import StrongerAttackers, judge_with_stronger
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.records import Model


@dataclass(frozen=True)
class AuditOptions:
    """What to run. ``estimators=None`` runs every estimator the model allows."""

    theory: TheoryOptions = field(default_factory=TheoryOptions)
    estimators: tuple[EstimatorName, ...] | None = None
    tail_fraction: float = 0.1
    #: Replay the first this many samples through filterpy as well (``None``: do not).
    cross_check: int | None = None
    #: The attacker (``None``: the paper's: every sensor, no actuator, predictor).
    access: AccessRequest | None = None


@dataclass(frozen=True, eq=False)
class EstimatorFinding:
    """One estimator replayed over the log.

    Attributes
    ----------
    error
        ``xc - xc^`` per sample (NaN where the log has no ``xc``), or ``None`` without ``xc``.
    actuator_error
        ``u - (Cc xc^ + Dc (y - y0))`` per sample, when the log has ``u`` but no ``xc`` and
        the model has ``Cc, Dc`` (``Cc`` times the state error: what the log can show).
    band
        ``sqrt(diag Sc(k))``, the theoretical standard deviation of each error component
        (kalman and observer; ``None`` for the replica, whose error has no model-free law).
    observed_leak_time
        First ``k`` from which ``||xc - xc^||^2 <= epsilon * prior`` holds to the end, with
        ``prior`` the theory's ``prior_trace``, or, for a model without a plant (no theory
        prior), the log's own ``mean ||xc||^2`` (what a listener knows with no data).
    """

    name: EstimatorName
    trace: EstimatorTrace
    error: FloatArray | None
    actuator_error: FloatArray | None
    band: FloatArray | None
    summary: ErrorSummary
    actuator_summary: ErrorSummary | None
    observed_leak_time: int | None
    #: The true errors of a mismatched attacker (``None`` for the paper's attacker).
    computed: ComputedErrors | None = None

    @property
    def diverged(self) -> bool:
        """The estimate overflowed (an unstable ``Ac`` amplifies its error without bound)."""
        return self.trace.diverged_at is not None

    def to_json(self) -> dict[str, Any]:
        t = self.trace
        doc: dict[str, Any] = {
            "final_error_rms": _finite_or_none(self.summary.final_error_rms),
            "relative_final_error": _finite_or_none(self.summary.relative_final_error),
            "tail_samples": self.summary.tail_samples,
            "observed_leak_time": self.observed_leak_time,
            "diverged_at": t.diverged_at,
        }
        if isinstance(t, PredictorTrace):
            doc["converged_at"] = t.converged_at
            doc["mean_nis"] = _finite_mean(t.nis)
        if self.actuator_summary is not None:
            a = self.actuator_summary
            doc["final_actuator_error_rms"] = _finite_or_none(a.final_error_rms)
            doc["relative_final_actuator_error"] = _finite_or_none(a.relative_final_error)
        if self.computed is not None:
            doc.update(self.computed.to_json())
        return doc


@dataclass(frozen=True, eq=False)
class AuditResult:
    """Everything one audit found; rendered by the JSON, report and ``.rrd`` writers."""

    log_path: str
    model: Model
    model_source: str
    theory: TheoryResult
    log: LogData
    estimators: dict[EstimatorName, EstimatorFinding]
    consistency: Consistency
    cross_check: CrossCheck | None = None
    #: ``--attacker-model``: where the attacker's own model came from.
    attacker_source: str | None = None

    @property
    def leaks(self) -> bool:
        """The verdict is one ``--fail-on-leak`` fails on."""
        return self.theory.verdict in (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)

    def leaks_against(self, against: str = "predictor") -> bool:
        """``--fail-on-leak --against``: the attacker judged leaks (``predictor``), or it or
        any of ``stronger_attackers`` does (``any``)."""
        if self.leaks:
            return True
        stronger = self.theory.stronger_attackers
        return against == "any" and isinstance(stronger, StrongerAttackers) and stronger.any_leaks

    @property
    def access(self) -> Access:
        """The attacker of the verdict and of the ``kalman`` entry."""
        if self.theory.access is not None:
            return self.theory.access
        return Access.paper(self.model.controller.n_y)

    def to_json(self) -> dict[str, Any]:
        """The audit JSON of docs/json.md: the verdict keys at the top level, then the log's findings."""
        log, dmg = self.log, self.log.damage
        src = self.attacker_source
        return {
            **self.theory.to_json(),
            "log": self.log_path,
            "model": self.model.name,
            "model_source": self.model_source,
            **({} if src is None else {"attacker_model_source": src}),
            "sample_time": log.sample_time,
            "sample_time_source": log.sample_time_source,
            "t0_ns": log.t0_ns,
            "samples": log.samples,
            "missing_samples": log.missing_samples,
            "damaged": dmg.damaged,
            "damage": {
                "chunks_total": dmg.chunks_total,
                "chunks_lost": dmg.chunks_lost,
                "crc_failures": dmg.crc_failures,
                "truncated": dmg.truncated,
                "summary_intact": dmg.summary_intact,
                "missing_ranges": [list(r) for r in dmg.missing_ranges],
                "nonfinite_samples": dmg.nonfinite_samples,
                "notes": list(dmg.notes),
                "dropped_messages": dmg.dropped_json(),
                "off_grid_messages": dmg.off_grid_messages,
            },
            "time_jitter": None if log.time_jitter is None else log.time_jitter.to_json(),
            "sources": [s.to_json() for s in log.sources],
            "model_matches_log": self.consistency.passed,
            "consistency": self.consistency.to_json(),
            "has_controller_state": log.xc is not None,
            "has_actuator": log.u is not None,
            "estimators": {name: f.to_json() for name, f in self.estimators.items()},
            "cross_check": None if self.cross_check is None else self.cross_check.to_json(),
        }


def audit(
    log: LogData,
    model: Model,
    options: AuditOptions | None = None,
    *,
    log_path: str = "<log>",
    model_source: str = "<model>",
    theory: TheoryResult | None = None,
) -> AuditResult:
    """Audit ``log`` against ``model`` (``theory`` may be passed in when already computed,
    by :func:`audit_theory` for the same attacker).

    Under an attacker other than the paper's (``options.access``), only the tapped
    channels are replayed: the ``kalman`` entry is the optimal estimator of the chosen
    kind on them (:func:`confaudit.maths.estimators.tapped.run_tapped`), and the
    observer and replica, which need every sensor, run only when every sensor is tapped.
    """
    opt = options or AuditOptions()
    th = theory if theory is not None else audit_theory(model, opt.theory, opt.access)
    access = th.access or Access.paper(model.controller.n_y)
    which = _which(model, opt.estimators, th, access)
    if access.is_paper(model.controller.n_y) or "kalman" not in which:
        traces = run_estimators(model, log.y, which, closed=th.closed)
    else:
        rest = tuple(w for w in which if w != "kalman")
        traces = {"kalman": run_tapped(model, access, log.y, log.u, closed=th.closed)}
        if rest:
            traces.update(run_estimators(model, log.y, rest, closed=th.closed))
    findings = {
        name: estimator_finding(name, trace, log, model, th, opt) for name, trace in traces.items()
    }
    return AuditResult(
        log_path=log_path,
        model=model,
        model_source=model_source,
        theory=th,
        log=log,
        estimators=findings,
        consistency=consistency_of(traces, log, model),
        cross_check=_cross_check(traces, log, model, th, opt.cross_check),
    )


def audit_theory(
    model: Model,
    options: TheoryOptions | None = None,
    access: AccessRequest | None = None,
    *,
    paper: TheoryResult | None = None,
) -> TheoryResult:
    """The model-only part of an audit: the verdict for the attacker ``access`` names
    (default the paper's), with its ``stronger_attackers``; ``paper`` may pass the paper
    attacker's :func:`confaudit.maths.theory.analyse` when already computed."""
    chosen = (access or AccessRequest()).resolve(model)
    result, _ = judge_with_stronger(model, chosen, options, paper)
    return result


def _which(
    model: Model,
    requested: Collection[EstimatorName] | None,
    th: TheoryResult,
    access: Access,
) -> tuple[EstimatorName, ...]:
    possible = tuple(applicable_estimators(model, th.closed))
    if not access.all_sensors(model.controller.n_y):
        # the observer and the replica are the paper's attacker's: they need every sensor
        possible = tuple(p for p in possible if p == "kalman")
    if requested is None:
        return possible
    for name in requested:
        if name not in possible:
            raise ModelError(
                f"{name} is not possible with this model (possible: {', '.join(possible)})",
                parameter="estimators",
            )
    return tuple(requested)


def _cross_check(
    traces: dict[EstimatorName, EstimatorTrace],
    log: LogData,
    model: Model,
    th: TheoryResult,
    samples: int | None,
) -> CrossCheck | None:
    """The kalman estimate of the first ``samples`` held to filterpy's (a second engine)."""
    if samples is None:
        return None
    kalman = traces.get("kalman")
    if isinstance(kalman, TappedTrace):
        raise ModelError(
            "the filterpy cross-check replays the paper's attacker (every sensor, the "
            "predictor); the tapped estimator is tested against filterpy in the test suite",
            parameter="cross_check",
        )
    if not isinstance(kalman, PredictorTrace) or th.closed is None:
        raise ModelError(
            "the cross-check replays the kalman estimator, which needs the plant model "
            "and a stable closed loop",
            parameter="cross_check",
        )
    if samples < 1:
        raise ModelError(f"must be at least 1 sample, got {samples}", parameter="cross_check")
    n = min(samples, log.samples)
    c = model.controller
    offset = np.zeros(c.n_y) if c.y_offset is None else np.array(c.y_offset)
    z_hat = np.hstack([kalman.x_hat[:n], kalman.xc_hat[:n]])
    return cross_check(th.closed, np.asarray(log.y[:n]), offset, kalman.missing[:n], z_hat)


def estimator_finding(
    name: EstimatorName,
    trace: EstimatorTrace,
    log: LogData,
    model: Model,
    th: TheoryResult,
    opt: AuditOptions,
) -> EstimatorFinding:
    """One estimator's trace beside the log: its error, band, summaries and leak time."""
    xc_hat = trace.xc_hat
    if trace.diverged_at is not None:
        # past the overflow the estimate is meaningless: its error is infinite, not unknown
        xc_hat = np.array(xc_hat)
        xc_hat[trace.diverged_at :] = np.inf
    c = model.controller
    # an identified realization's state is the logged xc only up to a change of basis
    xc = None if c.state_basis == "identified" else log.xc
    error = None if xc is None else np.asarray(xc - xc_hat)
    summary = (
        error_summary(error, xc, opt.tail_fraction)
        if error is not None and xc is not None
        else ErrorSummary(None, None, 0)
    )
    act = act_summary = None
    if xc is None and log.u is not None and c.C is not None:
        # without a comparable state, the actuator channel is what shows the estimate's error
        act = actuator_error(c, log.y, log.u, xc_hat)
        act_summary = error_summary(act, log.u, opt.tail_fraction)
    band = (
        np.sqrt(np.clip(trace.sigma_c_diag, 0.0, None))
        if isinstance(trace, PredictorTrace)
        else None
    )
    observed = None
    prior = th.prior_trace if th.prior_trace is not None else _empirical_prior(xc)
    if error is not None and prior is not None:
        observed = _observed_leak_time(error, th.options.epsilon * prior)
    return EstimatorFinding(name, trace, error, act, band, summary, act_summary, observed)


def _empirical_prior(xc: FloatArray | None) -> float | None:
    """``mean ||xc||^2`` over the logged samples: the stationary ``tr Sc0`` if the log is."""
    if xc is None:
        return None
    ok = np.all(np.isfinite(xc), axis=1)
    return float(np.mean(np.sum(xc[ok] ** 2, axis=1))) if np.any(ok) else None


def _observed_leak_time(error: FloatArray, threshold: float) -> int | None:
    with np.errstate(over="ignore", invalid="ignore"):
        sq = np.sum(error**2, axis=1)
    known = ~np.isnan(sq)
    above = known & (sq > threshold)
    if not np.any(known):
        return None
    if not np.any(above):
        return int(np.flatnonzero(known)[0])
    last = int(np.flatnonzero(above)[-1])
    after = np.flatnonzero(known[last + 1 :])
    return last + 1 + int(after[0]) if after.size else None


def consistency_of(
    traces: dict[EstimatorName, EstimatorTrace], log: LogData, model: Model
) -> Consistency:
    """The consistency test of model against log: the optimal predictor's NIS when it ran,
    else the controller equation on the logged ``xc``, else none."""
    kalman = traces.get("kalman")
    if isinstance(kalman, TappedTrace) and kalman.nis_dof is not None:
        return nis_consistency(kalman.nis, kalman.nis_dof)
    if isinstance(kalman, PredictorTrace):
        return nis_consistency(kalman.nis, model.controller.n_y)
    if log.xc is not None and model.controller.state_basis == "model":
        return controller_equation_consistency(model.controller, log.y, log.xc)
    return Consistency("none", None, None, None, None, None, 0)


def _finite_or_none(x: float | None) -> float | None:
    """JSON has no infinity: a diverged error is reported as null beside ``diverged_at``."""
    return x if x is not None and np.isfinite(x) else None


def _finite_mean(a: FloatArray) -> float | None:
    ok = np.isfinite(a)
    return float(np.mean(a[ok])) if np.any(ok) else None
