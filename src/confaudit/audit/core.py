"""The audit of one log: theory beside what the log shows.

:func:`audit` combines, for a log already on its sample grid (:class:`LogData`) and a
model: the verdict of :mod:`confaudit.maths.theory` (for the attacker that
``AuditOptions.access`` names, with its ``stronger_attackers``); each applicable
estimator of :mod:`confaudit.maths.estimators.replay` replayed over the log's
measurements (under an attacker other than the paper's, the ``kalman`` entry is its
optimal estimator on the tapped channels, :mod:`confaudit.maths.estimators.tapped`);
its error against the logged controller state (or seen through the actuator channel);
the theoretical band ``+-sqrt(diag Sc(k))``; and the consistency test of model against
log (:mod:`confaudit.maths.findings`). The result is one object that the JSON,
Markdown/HTML and Rerun outputs all render. No files are touched here.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray
from confaudit.audit.analyse import Analyser, Analysis, AnalysisOptions, AuditSeries, Tap
from confaudit.audit.mismatch import ComputedErrors
from confaudit.errors import MissingDependencyError, ModelError, OutputError
from confaudit.logs.logdata import LogData, LogInfo
from confaudit.maths.access import Access, AccessRequest
from confaudit.maths.estimators.crosscheck import CrossCheck
from confaudit.maths.estimators.registry import KALMAN
from confaudit.maths.estimators.replay import (
    EstimatorName,
    EstimatorTrace,
    applicable_estimators,
)
from confaudit.maths.findings import Consistency, ErrorSummary
from confaudit.maths.reference import KnownReference
from confaudit.maths.segments import Segmentation
from confaudit.maths.stronger import StrongerAttackers, judge_with_stronger
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict, leak_sentence
from confaudit.model._display import html_block, log10_or_nan, num, svg_lines, text_repr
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
    summary, actuator_summary
        ``final_error_rms`` and its relative value over the tail, of ``xc - xc^`` (needs
        ``xc`` in the log) and of ``u - (Cc xc^ + Dc (y - y0))`` (when the log has ``u``
        but no ``xc`` and the model has ``Cc, Dc``: ``Cc`` times the state error).
    observed_leak_time
        First ``k`` from which ``||xc - xc^||^2 <= epsilon * prior`` holds to the end, with
        ``prior`` the theory's ``prior_trace``, or, for a model without a plant (no theory
        prior), the log's own ``mean ||xc||^2`` (what a listener knows with no data).
    diverged_at, converged_at, mean_nis
        First ``k`` with a non-finite estimate; first ``k`` at which the covariance froze
        and the mean of the finite NIS (predictors only, else ``None``).
    final_covariance
        ``Sz`` after the last sample (predictors).
    series
        The decimated traces (:class:`~confaudit.audit.analyse.AuditSeries`).
    trace, error, actuator_error, band
        The whole per-sample traces, kept only by an in-memory audit
        (:func:`audit`): the trace of :mod:`confaudit.maths.estimators.replay`, ``xc -
        xc^`` (NaN where the log has no ``xc``; infinite from ``diverged_at`` on), the
        actuator error, and ``sqrt(diag Sc(k))``. ``None`` from a streaming audit.
    """

    name: EstimatorName
    predictor: bool
    summary: ErrorSummary
    actuator_summary: ErrorSummary | None
    observed_leak_time: int | None
    diverged_at: int | None
    converged_at: int | None
    mean_nis: float | None
    final_covariance: FloatArray | None
    has_error: bool
    has_actuator_error: bool
    trace: EstimatorTrace | None = None
    error: FloatArray | None = None
    actuator_error: FloatArray | None = None
    band: FloatArray | None = None
    #: The true errors of a mismatched attacker (``None`` for the paper's attacker).
    computed: ComputedErrors | None = None

    @property
    def diverged(self) -> bool:
        """The estimate diverged: its error overflowed, or outgrew the logged signal by
        :data:`~confaudit.maths.blockstats.GROWTH_FACTOR` (an unstable ``Ac`` amplifies
        its error without bound)."""
        return self.diverged_at is not None

    @property
    def has_band(self) -> bool:
        """The estimator has a theoretical band ``sqrt(diag Sc(k))`` (kalman, observer)."""
        return self.predictor

    def _display_rows(self) -> list[tuple[str, str]]:
        s, a = self.summary, self.actuator_summary
        rows = [("estimate", "predictor" if self.predictor else "replica/filter")]
        if self.has_error:
            rows.append(
                (
                    "final error rms",
                    f"{num(s.final_error_rms)} (relative {num(s.relative_final_error)})",
                )
            )
        if a is not None:
            rows.append(
                (
                    "final actuator error rms",
                    f"{num(a.final_error_rms)} (relative {num(a.relative_final_error)})",
                )
            )
        rows.append(("observed leak time", _k(self.observed_leak_time)))
        rows.append(("diverged at", _k(self.diverged_at)))
        if self.predictor:
            rows += [
                ("covariance froze at", _k(self.converged_at)),
                ("mean NIS", num(self.mean_nis)),
            ]
        return rows

    def __repr__(self) -> str:
        head = f"{self.name}, observed leak time {_k(self.observed_leak_time)}"
        if self.diverged:
            head += f", diverged at k = {self.diverged_at}"
        return text_repr("EstimatorFinding", head, self._display_rows())

    def _repr_html_(self) -> str:
        left = "leaves" if self.observed_leak_time is None else "reaches"
        sentence = f"the {self.name} estimate {left} the theory's threshold" + (
            "" if self.observed_leak_time is None else f" at k = {self.observed_leak_time}"
        )
        plot = ""
        if self.error is not None and self.error.shape[0] > 1:
            # log-spaced samples: the leak is at the start, the settled error at the end
            n = self.error.shape[0]
            k = np.unique(np.geomspace(1, n - 1, 400).astype(np.int64))
            with np.errstate(over="ignore", invalid="ignore"):
                norm = np.sqrt(np.sum(np.asarray(self.error)[k] ** 2, axis=1))
            plot = svg_lines(
                f"log10 |xc - xc^| ({self.name})",
                [(self.name, np.log10(k), log10_or_nan(norm))],
                x_label="log10 k",
            )
        return html_block(f"Estimator {self.name}", sentence + ".", self._display_rows(), plot)

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "final_error_rms": _finite_or_none(self.summary.final_error_rms),
            "relative_final_error": _finite_or_none(self.summary.relative_final_error),
            "tail_samples": self.summary.tail_samples,
            "observed_leak_time": self.observed_leak_time,
            "diverged_at": self.diverged_at,
        }
        if self.predictor:
            doc["converged_at"] = self.converged_at
            doc["mean_nis"] = self.mean_nis
        if self.actuator_summary is not None:
            a = self.actuator_summary
            doc["final_actuator_error_rms"] = _finite_or_none(a.final_error_rms)
            doc["relative_final_actuator_error"] = _finite_or_none(a.relative_final_error)
        if self.computed is not None:
            doc.update(self.computed.to_json())
        return doc


@dataclass(frozen=True, eq=False)
class AuditResult:
    """Everything one audit found; rendered by the JSON, report and ``.rrd`` writers.

    ``log`` is the log's description (a :class:`~confaudit.logs.logdata.LogData` with its
    arrays from an in-memory audit, a :class:`~confaudit.logs.logdata.LogInfo` from a
    streaming one); ``series`` the decimated traces the report and the ``.rrd`` draw.
    """

    log_path: str
    model: Model
    model_source: str
    theory: TheoryResult
    log: LogInfo
    estimators: dict[EstimatorName, EstimatorFinding]
    consistency: Consistency
    series: AuditSeries
    cross_check: CrossCheck | None = None
    #: ``--attacker-model``: where the attacker's own model came from.
    attacker_source: str | None = None
    #: Where the loop is not the model (:mod:`confaudit.maths.segments`): the audit read
    #: ``segments.audited`` alone; ``None`` when nothing was left out.
    segments: Segmentation | None = None
    #: ``--reference``: the logged setpoint, removed from the arrays before the audit.
    reference: KnownReference | None = None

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

    def _display_rows(self) -> list[tuple[str, str]]:
        log, th = self.log, self.theory
        ts = log.sample_time
        rows = [
            ("log", f"{self.log_path}: {log.samples} samples at Ts = {ts:g} s"),
            ("model", f"{self.model.name or 'unnamed'} (from {self.model_source})"),
            ("leak time", _k(th.leak_time, ts)),
            ("residual ratio", num(th.residual_ratio)),
            ("model matches log", num(self.consistency.passed)),
        ]
        for name, f in self.estimators.items():
            s = f.summary if f.has_error else f.actuator_summary
            what = "error" if f.has_error else "actuator error"
            rms = "" if s is None else f"final {what} rms {num(s.final_error_rms)}, "
            rows.append((name, f"{rms}observed leak time {_k(f.observed_leak_time, ts)}"))
        return rows

    def __repr__(self) -> str:
        th = self.theory
        when = (
            "" if th.leak_time is None else f", leak time {_k(th.leak_time, self.log.sample_time)}"
        )
        return text_repr("AuditResult", f"verdict {th.verdict.value}{when}", self._display_rows())

    def _repr_html_(self) -> str:
        """The verdict sentence, the numbers of the audit and each estimator's error norm
        (its logarithmic bins' largest value, as in the report) as SVG."""

        th = self.theory
        lines = []
        for name, series in self.series.estimators.items():
            d = series.get("error_norm@log")
            if d is not None and d.edges.size > 1:
                lines.append(
                    (name, np.log10(np.maximum(d.edges[:-1], 1)), log10_or_nan(d.hi[:, 0]))
                )
        plot = svg_lines("log10 |xc - xc^| per estimator", lines, x_label="log10 k")
        sentence = leak_sentence(th, self.log.sample_time)
        if self.consistency.passed is False:
            sentence += " The model does not fit this log (consistency test failed)."
        return html_block(f"Verdict: {th.verdict.value}", sentence, self._display_rows(), plot)

    def to_arrays(self) -> dict[str, npt.NDArray[Any]]:
        """The per-sample traces as columns: ``k``, ``t`` (seconds since the log's start),
        ``y[j]``, ``xc[j]``, ``u[j]`` (as the log has them), then per estimator
        ``NAME.estimate[j]``, ``NAME.error[j]``, ``NAME.band[j]`` (``sqrt(diag Sc(k))``),
        ``NAME.actuator_error[j]`` as it has them; NaN where a value is missing.

        Raises
        ------
        OutputError
            An audit that kept no per-sample traces (a streaming audit: ``keep_traces``).
        """
        log = self.log
        if not isinstance(log, LogData) or any(f.trace is None for f in self.estimators.values()):
            raise OutputError(
                "only an audit that kept its traces has them: audit with keep_traces=True"
            )
        k = np.arange(log.samples)
        out: dict[str, npt.NDArray[Any]] = {"k": k, "t": k * log.sample_time}

        def add(prefix: str, a: Any) -> None:
            if a is None:
                return
            a = np.asarray(a)
            for j in range(a.shape[1]):
                out[f"{prefix}[{j}]"] = a[:, j]

        add("y", log.y)
        add("xc", log.xc)
        add("u", log.u)
        for name, f in self.estimators.items():
            assert f.trace is not None
            add(f"{name}.estimate", f.trace.xc_hat)
            add(f"{name}.error", f.error)
            add(f"{name}.band", f.band)
            add(f"{name}.actuator_error", f.actuator_error)
        return out

    def to_pandas(self) -> Any:
        """:meth:`to_arrays` as a ``pandas.DataFrame`` indexed by ``k``.

        Raises
        ------
        MissingDependencyError
            pandas is not installed (:meth:`to_arrays` needs only numpy).
        OutputError
            As :meth:`to_arrays`.
        """
        try:
            import pandas as pd
        except ImportError:
            raise MissingDependencyError(
                "to_pandas needs pandas (pip install pandas); to_arrays gives the same columns"
            ) from None
        cols = self.to_arrays()
        return pd.DataFrame(cols).set_index("k")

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
            **_log_metadata(log.metadata),
            "model_matches_log": self.consistency.passed,
            "consistency": self.consistency.to_json(),
            "has_controller_state": log.has_xc,
            "has_actuator": log.has_u,
            "estimators": {name: f.to_json() for name, f in self.estimators.items()},
            "cross_check": None if self.cross_check is None else self.cross_check.to_json(),
            **({} if self.segments is None else {"segments": self.segments.to_json()}),
            **({} if self.reference is None else {"reference": self.reference.to_json()}),
        }


def _log_metadata(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, Any]:
    """The ``log_metadata`` key: the log's own metadata records (a ULog file's info and
    parameters), absent when it has none besides confaudit's own ``confaudit`` record."""
    records = {name: dict(r) for name, r in metadata.items() if name != "confaudit"}
    return {"log_metadata": records} if records else {}


def chosen_estimators(
    model: Model, requested: Collection[EstimatorName] | None, th: TheoryResult
) -> tuple[EstimatorName, ...]:
    """The estimators an audit runs: ``requested`` (each must be possible), else all.
    The observer and the replica are the paper's attacker's: they need every sensor."""
    possible = tuple(applicable_estimators(model, th.closed))
    if not _access(model, th).all_sensors(model.controller.n_y):
        possible = tuple(p for p in possible if p == KALMAN)
    if requested is None:
        return possible
    for name in requested:
        if name not in possible:
            raise ModelError(
                f"{name} is not possible with this model (possible: {', '.join(possible)})",
                parameter="estimators",
            )
    return tuple(requested)


def analyser(
    model: Model,
    theory: TheoryResult,
    options: AuditOptions,
    *,
    samples: int,
    has_xc: bool,
    has_u: bool,
    keep_traces: bool = False,
    tap: Tap | None = None,
    decimate: bool = True,
) -> Analyser:
    """The :class:`~confaudit.audit.analyse.Analyser` of an audit of ``samples`` rows."""
    return Analyser(
        model,
        theory,
        AnalysisOptions(
            estimators=chosen_estimators(model, options.estimators, theory),
            tail_fraction=options.tail_fraction,
            cross_check=options.cross_check,
            access=_access(model, theory),
        ),
        samples=samples,
        has_xc=has_xc,
        has_u=has_u,
        keep_traces=keep_traces,
        tap=tap,
        decimate=decimate,
    )


def audit_result(
    analysis: Analysis,
    log: LogInfo,
    model: Model,
    theory: TheoryResult,
    *,
    log_path: str,
    model_source: str,
    attacker_source: str | None = None,
) -> AuditResult:
    """The :class:`AuditResult` of a finished analysis of ``log``."""
    findings = {
        name: EstimatorFinding(
            name=name,
            predictor=a.predictor,
            summary=a.summary,
            actuator_summary=a.actuator_summary,
            observed_leak_time=a.observed_leak_time,
            diverged_at=a.diverged_at,
            converged_at=a.converged_at,
            mean_nis=a.mean_nis,
            final_covariance=a.final_covariance,
            has_error=analysis.compared_xc,
            has_actuator_error=a.actuator_summary is not None,
            trace=a.trace,
            error=a.error,
            actuator_error=a.actuator_error,
            band=a.band,
        )
        for name, a in analysis.estimators.items()
    }
    return AuditResult(
        log_path=log_path,
        model=model,
        model_source=model_source,
        theory=theory,
        log=log,
        estimators=findings,
        consistency=analysis.consistency,
        series=analysis.series,
        cross_check=analysis.cross_check,
        attacker_source=attacker_source,
    )


def audit(
    log: LogData,
    model: Model,
    options: AuditOptions | None = None,
    *,
    log_path: str = "<log>",
    model_source: str = "<model>",
    theory: TheoryResult | None = None,
    tap: Tap | None = None,
    keep_traces: bool = True,
    decimate: bool = True,
) -> AuditResult:
    """Audit ``log`` against ``model`` in memory, keeping every per-sample trace (or, with
    ``keep_traces=False``, what a streaming audit keeps: decimated traces if
    ``decimate``, and the log's description without its arrays).

    ``theory`` may be passed in when already computed (by :func:`audit_theory` for the
    same attacker). The numbers are those of the streaming audit of the same log
    (:mod:`confaudit.audit.analyse`: one block here).

    Under an attacker other than the paper's (``options.access``), only the tapped
    channels are replayed: the ``kalman`` entry is the optimal estimator of the chosen
    kind on them (:class:`confaudit.maths.estimators.tapped.TappedStepper`), and the
    observer and replica, which need every sensor, run only when every sensor is tapped.
    """
    opt = options or AuditOptions()
    th = theory if theory is not None else audit_theory(model, opt.theory, opt.access)
    an = analyser(
        model,
        th,
        opt,
        samples=log.samples,
        has_xc=log.xc is not None,
        has_u=log.u is not None,
        keep_traces=keep_traces,
        tap=tap,
        decimate=decimate,
    )
    an.add(log.y, log.xc, log.u)
    described = log if keep_traces else log.info
    return audit_result(
        an.finish(), described, model, th, log_path=log_path, model_source=model_source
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


def _access(model: Model, th: TheoryResult) -> Access:
    return th.access if th.access is not None else Access.paper(model.controller.n_y)


def _finite_or_none(x: float | None) -> float | None:
    """JSON has no infinity: a diverged error is reported as null beside ``diverged_at``."""
    return x if x is not None and np.isfinite(x) else None


def _k(k: int | None, sample_time: float | None = None) -> str:
    """``k = 24 (12 s)``, or ``n/a``."""
    if k is None:
        return "n/a"
    return f"k = {k}" + ("" if sample_time is None else f" ({k * sample_time:g} s)")
