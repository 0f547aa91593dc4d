"""The audit of a log for an attacker with its own model (``audit --attacker-model``).

The estimators replayed over the log are built from the attacker's model; the verdict is
that of :func:`confaudit.maths.mismatch_verdict.analyse_mismatch` (its true error, from
the augmented system), each estimator also gets its true error on this log's samples
(:func:`confaudit.audit.mismatch.true_errors`), and the consistency test stays the true
model's against the log (the question is whether the truth describes the data). No files.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from confaudit._validate import frozen
from confaudit.audit.core import (
    AuditOptions,
    AuditResult,
    consistency_of,
    estimator_finding,
)
from confaudit.audit.mismatch import ComputedErrors, attacker_closed_loop, true_errors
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
from confaudit.maths.estimators.tapped import run_tapped
from confaudit.maths.mismatch_access import judge_attacker_model
from confaudit.maths.theory import TheoryResult
from confaudit.model.records import Model


def audit_with_attacker_model(
    log: LogData,
    model: Model,
    attacker: Model,
    options: AuditOptions | None = None,
    *,
    log_path: str = "<log>",
    model_source: str = "<model>",
    attacker_source: str = "<attacker model>",
    theory: TheoryResult | None = None,
) -> AuditResult:
    """Audit ``log`` (recorded from ``model``) for the attacker whose model is ``attacker``."""
    opt = options or AuditOptions()
    access = (opt.access or AccessRequest()).resolve(model)
    if not access.is_paper(model.controller.n_y):
        return _tapped(log, model, attacker, access, opt, log_path, model_source, attacker_source)
    th = theory if theory is not None else judge_attacker_model(model, attacker, access, opt.theory)
    acl = attacker_closed_loop(attacker)
    possible = applicable_estimators(attacker, acl)
    which = possible if opt.estimators is None else tuple(opt.estimators)
    for name in which:
        if name not in possible:
            raise ModelError(
                f"{name} is not possible with the attacker's model (possible: "
                f"{', '.join(possible)})",
                parameter="estimators",
            )
    traces = run_estimators(attacker, log.y, which, closed=acl)
    findings = {
        name: estimator_finding(name, t, log, attacker, th, opt) for name, t in traces.items()
    }
    missing = {name: f.trace.missing for name, f in findings.items()}
    for name, (computed, band) in true_errors(
        missing, model, th, attacker, acl, opt.tail_fraction
    ).items():
        f = findings[name]
        findings[name] = replace(f, computed=computed, band=f.band if band is None else band)
    return AuditResult(
        log_path=log_path,
        model=model,
        model_source=model_source,
        theory=th,
        log=log,
        estimators=findings,
        consistency=consistency_of(_truth_traces(model, log, th), log, model),
        cross_check=_cross_check(traces, log, attacker, opt.cross_check),
        attacker_source=attacker_source,
    )


def _truth_traces(
    model: Model, log: LogData, th: TheoryResult
) -> dict[EstimatorName, EstimatorTrace]:
    """The true model's kalman, for the consistency test of the truth against the log."""
    if "kalman" not in applicable_estimators(model, th.closed):
        return {}
    only: tuple[EstimatorName] = ("kalman",)
    return run_estimators(model, log.y, only, closed=th.closed)


def _cross_check(
    traces: dict[EstimatorName, EstimatorTrace],
    log: LogData,
    attacker: Model,
    samples: int | None,
) -> CrossCheck | None:
    """The attacker's kalman held to filterpy's on its own closed loop."""
    if samples is None:
        return None
    kalman = traces.get("kalman")
    acl = attacker_closed_loop(attacker)
    if not isinstance(kalman, PredictorTrace) or acl is None:
        raise ModelError(
            "the cross-check replays the kalman estimator, which needs the attacker's plant "
            "model and a stable closed loop",
            parameter="cross_check",
        )
    if samples < 1:
        raise ModelError(f"must be at least 1 sample, got {samples}", parameter="cross_check")
    n = min(samples, log.samples)
    c = attacker.controller
    offset = np.zeros(c.n_y) if c.y_offset is None else np.array(c.y_offset)
    z_hat = np.hstack([kalman.x_hat[:n], kalman.xc_hat[:n]])
    return cross_check(acl, np.asarray(log.y[:n]), offset, kalman.missing[:n], z_hat)


def _tapped(
    log: LogData,
    model: Model,
    attacker: Model,
    access: Access,
    opt: AuditOptions,
    log_path: str,
    model_source: str,
    attacker_source: str,
) -> AuditResult:
    """Issue 12's attacker with its own model: its optimal estimator on the tapped channels
    (:func:`run_tapped`, from the attacker's model), its stationary true error."""
    th = judge_attacker_model(model, attacker, access, opt.theory)
    if opt.estimators is not None and tuple(opt.estimators) != ("kalman",):
        raise ModelError(
            "only the kalman entry (the tapped attacker's optimal estimator) is replayed for "
            "an attacker other than the paper's",
            parameter="estimators",
        )
    acl = attacker_closed_loop(attacker)
    if acl is None or acl.Sigma0 is None:
        raise ModelError(
            "the attacker's model has no stable closed loop: its tapped estimator cannot start",
            parameter="attacker_model",
        )
    trace = run_tapped(attacker, access, log.y, log.u, closed=acl)
    f = estimator_finding("kalman", trace, log, attacker, th, opt)
    j = th.attacker
    bounded = bool(j is not None and th.attacker_error_trace is not None)
    value = th.attacker_error_trace if attacker.controller.state_basis == "model" else None
    n = log.samples
    err = None if value is None else frozen(np.full(n, value))
    f = replace(f, computed=ComputedErrors(err, None, bounded, opt.tail_fraction))
    return AuditResult(
        log_path=log_path,
        model=model,
        model_source=model_source,
        theory=th,
        log=log,
        estimators={"kalman": f},
        consistency=consistency_of(_truth_traces(model, log, th), log, model),
        cross_check=None,
        attacker_source=attacker_source,
    )
