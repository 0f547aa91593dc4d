"""The audit of a log for an attacker with its own model (``audit --attacker-model``).

The estimators replayed over the log are built from the attacker's model; the verdict is
that of :func:`confaudit.maths.mismatch_verdict.analyse_mismatch` (its true error, from
the augmented system), each estimator also gets its true error on this log's samples
(:func:`confaudit.audit.mismatch.true_errors`), and the consistency test stays the true
model's against the log (the question is whether the truth describes the data). The
replay is the streaming analyser's (:mod:`confaudit.audit.analyse`), over a log held in
memory: the true errors are a recursion over the log's whole sample pattern. No files.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from confaudit._validate import frozen
from confaudit.audit.analyse import Analyser, AnalysisOptions, Tap, with_band
from confaudit.audit.core import AuditOptions, AuditResult, audit_result
from confaudit.audit.mismatch import ComputedErrors, true_errors
from confaudit.errors import ModelError
from confaudit.logs.logdata import LogData
from confaudit.maths.access import AccessRequest
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.estimators.registry import KALMAN, REPLICA, EstimatorName
from confaudit.maths.estimators.replay import applicable_estimators, missing_samples
from confaudit.maths.findings import Consistency
from confaudit.maths.mismatch_access import judge_attacker_model
from confaudit.maths.mismatch_attacker import mismatched_attacker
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
    keep_traces: bool = True,
    traces: bool = True,
    tap: Tap | None = None,
) -> AuditResult:
    """Audit ``log`` (recorded from ``model``) for the attacker whose model is ``attacker``.

    ``keep_traces`` keeps every per-sample trace (as :func:`confaudit.audit.core.audit`);
    ``traces=False`` keeps no decimated ones either (an audit for its JSON alone).
    """
    opt = options or AuditOptions()
    access = (opt.access or AccessRequest()).resolve(model)
    # the attacker (its access, model and both closed loops) is built once, for all below
    setup = mismatched_attacker(
        model, attacker, access, closed=None if theory is None else theory.closed
    )
    th = (
        theory
        if theory is not None
        else judge_attacker_model(model, attacker, access, opt.theory, setup=setup)
    )
    acl = setup.own
    paper = setup.paper
    which = _which(attacker, acl, opt, paper)
    if not paper and (acl is None or acl.Sigma0 is None):
        raise ModelError(
            "the attacker's model has no stable closed loop: its tapped estimator cannot start",
            parameter="attacker_model",
        )
    if opt.cross_check is not None and KALMAN not in which:
        raise ModelError(
            "the cross-check replays the kalman estimator, which needs the attacker's plant "
            "model and a stable closed loop",
            parameter="cross_check",
        )
    an = Analyser(
        attacker,
        replace(th, closed=acl),
        AnalysisOptions(
            estimators=which,
            tail_fraction=opt.tail_fraction,
            cross_check=opt.cross_check,
            access=None if paper else access,
        ),
        samples=log.samples,
        has_xc=log.xc is not None,
        has_u=log.u is not None,
        keep_traces=keep_traces,
        tap=tap,
        decimate=traces,
    )
    an.add(log.y, log.xc, log.u)
    analysis = an.finish()
    computed: dict[EstimatorName, ComputedErrors] = {}
    if paper:
        miss = missing_samples(np.asarray(log.y))
        found = true_errors(dict.fromkeys(which, miss), model, th, attacker, acl, opt.tail_fraction)
        for name, (errors, band) in found.items():
            computed[name] = errors
            if band is not None:
                analysis = with_band(analysis, name, band)
    else:
        bounded = bool(th.attacker is not None and th.attacker_error_trace is not None)
        value = th.attacker_error_trace if attacker.controller.state_basis == "model" else None
        err = None if value is None else frozen(np.full(log.samples, value))
        computed[KALMAN] = ComputedErrors(err, None, bounded, opt.tail_fraction)
    result = audit_result(
        analysis,
        log if keep_traces else log.info,
        model,
        th,
        log_path=log_path,
        model_source=model_source,
        attacker_source=attacker_source,
    )
    findings = {
        name: replace(f, computed=computed.get(name)) for name, f in result.estimators.items()
    }
    return replace(result, estimators=findings, consistency=_truth_consistency(model, log, th))


def _which(
    attacker: Model, acl: ClosedLoop | None, opt: AuditOptions, paper: bool
) -> tuple[EstimatorName, ...]:
    """The attacker's estimators: those its model allows (only ``kalman``, its optimal
    estimator on the tapped channels, for an attacker other than the paper's)."""
    if not paper:
        if opt.estimators is not None and tuple(opt.estimators) != (KALMAN,):
            raise ModelError(
                "only the kalman entry (the tapped attacker's optimal estimator) is replayed "
                "for an attacker other than the paper's",
                parameter="estimators",
            )
        return (KALMAN,)
    possible = applicable_estimators(attacker, acl)
    which = possible if opt.estimators is None else tuple(opt.estimators)
    for name in which:
        if name not in possible:
            raise ModelError(
                f"{name} is not possible with the attacker's model (possible: "
                f"{', '.join(possible)})",
                parameter="estimators",
            )
    return which


def _truth_consistency(model: Model, log: LogData, th: TheoryResult) -> Consistency:
    """The true model's consistency test against the log (its kalman's NIS, else the
    controller equation on the logged ``xc``), joined by its replica's replay of the
    logged ``u`` as in a plain audit; ``th.closed`` is the true closed loop."""
    possible = applicable_estimators(model, th.closed)
    names: tuple[EstimatorName, ...] = tuple(n for n in (KALMAN, REPLICA) if n in possible)
    an = Analyser(
        model,
        replace(th, access=None),
        AnalysisOptions(estimators=names),
        samples=log.samples,
        has_xc=log.xc is not None,
        has_u=log.u is not None,
        decimate=False,
    )
    an.add(log.y, log.xc, log.u)
    return an.finish().consistency
