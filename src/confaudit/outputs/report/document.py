"""The audit report for people: Markdown with PNG plots beside it, or one HTML page.

The verdict comes first, as a sentence an operator understands
(:func:`confaudit.outputs.text.leak_sentence`) followed by what the log itself shows; then
the numbers (every verdict key of docs/json.md and each estimator's final error), the
paper's assumptions, the consistency test of model against log, damage and gaps, the
plots (:mod:`confaudit.outputs.report.plots`) and where the data came from. The same blocks
(:mod:`confaudit.outputs.report.render`) give the Markdown, the HTML and, without the plots,
the text document inside the ``.rrd`` (:func:`verdict_markdown`).

Every file goes through :mod:`confaudit._atomic`; the PNGs are written before the
Markdown that refers to them.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Literal

from confaudit import _atomic
from confaudit.audit.core import AuditResult, EstimatorFinding
from confaudit.errors import OutputError
from confaudit.logs.logdata import SourceInfo
from confaudit.logs.sources import recorder as recorder_line
from confaudit.maths.blockstats import GROWTH_FACTOR
from confaudit.maths.findings import ALPHA, CONTROLLER_RESIDUAL_TOL
from confaudit.maths.stronger import StrongerAttackers
from confaudit.maths.theory import Verdict
from confaudit.model.channels import channel_names
from confaudit.outputs._format import num
from confaudit.outputs._series import ROUNDING
from confaudit.outputs.attacker_text import attacker_line
from confaudit.outputs.channels_text import channel_rows
from confaudit.outputs.report.attacker import ATTACKER_ASSUMPTION_TEXT, attacker_model_blocks
from confaudit.outputs.report.render import (
    Block,
    Bullets,
    Heading,
    Image,
    Para,
    Table,
    to_html,
    to_markdown,
)
from confaudit.outputs.text import leak_sentence

ReportFormat = Literal["md", "html"]

#: What each assumption of the paper (Section 2.1) asks, by the names the verdict uses.
ASSUMPTION_TEXT = {
    "stabilizable": "(A, B) is stabilizable (Assumption 1.1)",
    "detectable": "(C, A) is detectable (Assumption 1.2)",
    "no_uncontrollable_unit_circle_modes": "(A, Σw^½) has no uncontrollable mode on the unit "
    "circle (Assumption 1.3): the attacker's Riccati equation has a solution",
    "controller_minimal": "the controller (Ac, Bc, Cc, Dc) is a minimal realisation (Assumption 1.4)",
    "closed_loop_stable": "the closed loop is stable, ρ(Az') < 1 (Assumption 2): the stationary "
    "covariance Σ0 the attacker starts from exists",
    "attacker_knowledge": "the attacker hears every sensor and no actuator (Assumption 4); "
    "otherwise the paper's theorems do not cover it and the verdict is numerical",
    "timely_estimate": "the attacker predicts, x̂c(k) from y(0..k−1) (Assumption 5); a filter "
    "or a smoother holding the recording is not covered by the paper's theorems",
}
#: Missing-sample ranges listed one by one before the rest are counted.
MAX_RANGES = 20


def write_report(result: AuditResult, path: str | os.PathLike[str]) -> list[Path]:
    """Write the report to ``path`` (``.md``: Markdown with PNGs beside it; ``.html``: one
    self-contained page) and return every file written, the report first.

    Raises
    ------
    OutputError
        Another suffix, or a file that cannot be written.
    """
    target = Path(path)
    fmt = report_format(target)
    _atomic.check_writable(target)
    stem = target.stem
    images = [
        Image(f"{stem}-{tag}.png", alt, caption, png) for tag, alt, caption, png in _figures(result)
    ]
    blocks = report_blocks(result, images)
    if fmt == "html":
        _atomic.write_text(target, to_html(blocks, title=_title(result)))
        return [target]
    written = []
    for img in images:
        png_path = target.with_name(img.file_name)
        _atomic.write_bytes(png_path, img.png)
        written.append(png_path)
    _atomic.write_text(target, to_markdown(blocks))
    return [target, *written]


def report_format(path: str | os.PathLike[str]) -> ReportFormat:
    """``md`` or ``html`` from the suffix; anything else is an :class:`OutputError`."""
    suffix = Path(path).suffix.lower()
    if suffix == ".md":
        return "md"
    if suffix in (".html", ".htm"):
        return "html"
    raise OutputError(f"{path}: a report is .md (Markdown with PNGs) or .html, not {suffix!r}")


def verdict_markdown(result: AuditResult) -> str:
    """The report's text without plots (for the ``.rrd``'s text document)."""
    return to_markdown(report_blocks(result, None))


def report_blocks(result: AuditResult, images: list[Image] | None) -> list[Block]:
    """The report as blocks; ``images=None`` leaves out the plots section."""
    blocks: list[Block] = [Heading(1, _title(result))]
    blocks += _verdict(result)
    blocks += _numbers(result)
    blocks += attacker_model_blocks(result)
    blocks += _assumptions(result)
    blocks += _consistency(result, images)
    blocks += _damage(result)
    if images is not None:
        plots = [i for i in images if not i.file_name.endswith("-consistency.png")]
        if plots:
            blocks.append(Heading(2, "Plots"))
            blocks += plots
    blocks += _about(result)
    return blocks


# --- sections ---------------------------------------------------------------------------


def _title(result: AuditResult) -> str:
    return f"Confidentiality audit of {Path(result.log_path).name}"


def _verdict(result: AuditResult) -> list[Block]:
    th, log = result.theory, result.log
    out: list[Block] = [
        Para(f"**Verdict: {th.verdict.value}.** {leak_sentence(th, log.sample_time)}")
    ]
    c = result.consistency
    if c.passed is False:
        out.append(
            Para(
                "**The verdict was computed with a model that does not fit these data** "
                f"({_consistency_numbers(result)}). Check the model before trusting it.",
                "warning",
            )
        )
    d = log.damage
    if d.damaged or log.missing_samples:
        lost = f"{d.chunks_lost} chunk(s) lost, " if d.damaged else ""
        out.append(
            Para(
                f"The log is {'damaged' if d.damaged else 'incomplete'}: {lost}"
                f"{log.missing_samples} of {log.samples} samples missing "
                "(see Damage and gaps). The estimators predicted across the gaps.",
                "warning",
            )
        )
    stronger = th.stronger_attackers
    if isinstance(stronger, StrongerAttackers) and stronger.warning:
        out.append(Para(stronger.warning, "warning"))
    out += [Para(n, "warning") for n in th.notes]
    seen = [_observed(result, f) for f in result.estimators.values()]
    if seen:
        out += [Para("What this log shows:"), Bullets(tuple(seen))]
    return out + attacker_blocks(result)


def attacker_blocks(result: AuditResult) -> list[Block]:
    """Who was judged, and the stronger attackers' verdicts (their warning, if any, is
    with the verdict's other warnings)."""
    th = result.theory
    names = channel_names(result.model)
    line = attacker_line(th, names)
    out: list[Block] = [Para(line[0].upper() + line[1:] + ".")]
    stronger = th.stronger_attackers
    if isinstance(stronger, StrongerAttackers):
        rows = tuple(
            (
                a.access.label(*names),
                a.why,
                a.verdict.value,
                _pct(a.residual_ratio) if a.residual_ratio is not None else "n/a",
                "**yes**" if a.changes_verdict else "no",
            )
            for a in stronger.attackers
        )
        if rows:
            out.append(
                Table(("stronger attacker", "why", "verdict", "error / prior", "changes it"), rows)
            )
    return out


def _observed(result: AuditResult, f: EstimatorFinding) -> str:
    """One estimator's record in this log, in words."""
    ts = result.log.sample_time
    name = f"**{f.name}**"
    if f.diverged_at is not None:
        k = f.diverged_at
        return (
            f"{name}: diverged; its error grows without bound and passed {GROWTH_FACTOR:g} "
            f"times the size of the logged signal (or overflowed) at k = {k} ({k * ts:g} s), "
            "as Theorem 2 predicts for ρ(Ac) > 1."
        )
    s = f.summary
    if s.final_error_rms is None:
        a = f.actuator_summary
        if a is not None and a.relative_final_error is not None:
            return (
                f"{name}: the log has no controller state; seen through the actuator the "
                f"estimate's error ends at {_pct(a.relative_final_error)} of the actuator signal."
            )
        return f"{name}: ran; the log has no controller state or actuator to compare with."
    rel = s.relative_final_error
    end = "" if rel is None else f" ends at {_pct(rel)} of the controller state's size"
    if rel == 0.0:
        end = " ends at exactly 0"
    elif rel is not None and rel <= 100 * ROUNDING:
        end += " (double-precision rounding: exact)"
    if f.observed_leak_time is not None:
        k = f.observed_leak_time
        return (
            f"{name}: error below the leak threshold from k = {k} ({k * ts:g} s) to the end, and"
            f"{end}."
        )
    return f"{name}: error never stays below the leak threshold; it{end}."


def _numbers(result: AuditResult) -> list[Block]:
    th, log = result.theory, result.log
    ts = log.sample_time
    leak = (
        f"{th.leak_time} samples ({th.leak_time * ts:g} s)"
        if th.leak_time is not None
        else f"not within {th.options.horizon} samples"
    )
    rows = [
        ("`verdict`", f"**{th.verdict.value}**", _VERDICT_MEANING[th.verdict]),
        (
            "`perfectly_estimable`",
            _yes(th.perfectly_estimable),
            "Corollary 1: ρ(Ac) ≤ 1 and Σν = 0",
        ),
        ("`convergence`", th.convergence.value, "how tr Σc(k) tends to its limit"),
        ("`controller_spectral_radius`", num(th.controller_spectral_radius, ".6g"), "ρ(Ac)"),
        ("`closed_loop_spectral_radius`", num(th.closed_loop_spectral_radius, ".6g"), "ρ(Az')"),
        (
            "`attacker_error_trace`",
            num(th.attacker_error_trace),
            "tr Σc∞: the attacker's steady-state error on xc",
        ),
        ("`prior_trace`", num(th.prior_trace), "tr Σ0,c: what the attacker knows with no data"),
        ("`residual_ratio`", num(th.residual_ratio), "attacker_error_trace / prior_trace"),
        ("`leak_time`", leak, _leak_meaning(result)),
        ("`samples`", f"{log.samples} ({log.samples * ts:g} s at Ts = {ts:g} s)", "audited"),
        ("`missing_samples`", str(log.missing_samples), "grid points without a measurement"),
        ("`damaged`", _yes(log.damage.damaged), "truncated or corrupt chunks"),
        (
            "`model_matches_log`",
            "not tested" if result.consistency.passed is None else _yes(result.consistency.passed),
            "the consistency test below",
        ),
    ]
    est_rows = [_estimator_row(result, f) for f in result.estimators.values()]
    out: list[Block] = [Heading(2, "Numbers"), Table(("key", "value", "meaning"), tuple(rows))]
    if est_rows:
        tail = result.estimators[next(iter(result.estimators))].summary.tail_samples
        out += [
            Heading(3, "Estimators replayed over the log"),
            Para(
                f"Final errors are `sqrt(mean ‖xc − x̂c‖²)` over the last {tail} samples; "
                "relative to `sqrt(mean ‖xc‖²)` over the same samples."
            ),
            Table(
                (
                    "estimator",
                    "final_error_rms",
                    "relative_final_error",
                    "below threshold from k",
                    "Σz converged at k",
                    "mean NIS",
                    "diverged at k",
                ),
                tuple(est_rows),
            ),
        ]
    return out


def _leak_meaning(result: AuditResult) -> str:
    eps = f"{result.theory.options.epsilon:g}"
    if result.theory.prior_trace is None:
        return f"no plant model: first k with ‖Ac^k‖₂² ≤ {eps}, the replica's error bound"
    return f"first k with tr Σc(k) ≤ {eps} · prior_trace"


def _estimator_row(result: AuditResult, f: EstimatorFinding) -> tuple[str, ...]:
    s = f.summary
    predictor = f.predictor
    mean_nis = f.to_json().get("mean_nis") if predictor else None
    return (
        f.name,
        "∞" if f.diverged else num(s.final_error_rms),
        "∞" if f.diverged else num(s.relative_final_error),
        num(f.observed_leak_time),
        num(f.converged_at) if predictor else "—",
        num(mean_nis) if predictor and not f.diverged else "—",
        num(f.diverged_at) if f.diverged_at is not None else "—",
    )


def _assumptions(result: AuditResult) -> list[Block]:
    rows = []
    for name, ok in result.theory.assumptions.items():
        mark = "n/a (not in the model)" if ok is None else ("holds" if ok else "**VIOLATED**")
        text = ASSUMPTION_TEXT.get(name, ATTACKER_ASSUMPTION_TEXT.get(name, ""))
        rows.append((f"`{name}`", mark, text))
    out: list[Block] = [
        Heading(2, "Assumptions"),
        Table(("assumption", "", "meaning"), tuple(rows)),
    ]
    if any(ok is False for ok in result.theory.assumptions.values()):
        out.append(
            Para(
                "A violated assumption means the paper's theorems do not apply as stated: read "
                "the verdict as the model's arithmetic, not as a guarantee.",
                "warning",
            )
        )
    return out


def _consistency(result: AuditResult, images: list[Image] | None) -> list[Block]:
    c = result.consistency
    out: list[Block] = [Heading(2, "Consistency test: does the model fit the log?")]
    if c.method == "nis-chi2":
        out.append(
            Para(
                "The attacker's Kalman filter replays the measurements. If the model describes "
                "the data, its normalised innovations squared (NIS) are independent and "
                f"χ²({result.model.controller.n_y}) per sample, so their sum over the usable "
                "samples is χ² with as many degrees of freedom; the model passes when the sum "
                f"lies inside the two-sided {1 - ALPHA:g} interval."
            )
        )
    elif c.method == "controller-equation":
        out.append(
            Para(
                "Without a plant model there are no innovations; instead the logged controller "
                "state must obey the controller's own equation `xc(k+1) = Ac xc(k) + Bc (y(k) − "
                f"y0)` to a relative residual of at most {CONTROLLER_RESIDUAL_TOL:g}."
            )
        )
    elif c.method == "actuator-replay":
        out.append(Para(_REPLAY_TEXT))
    else:
        out.append(Para("No test applies: the model has no plant and the log no controller state."))
        return out
    if c.actuator_replay is not None and c.method != "actuator-replay":
        out.append(Para(_REPLAY_TEXT))
    if c.passed is None:
        out.append(Para("Not tested: no usable samples."))
        return out
    outcome = "**passed**" if c.passed else "**FAILED**"
    out.append(Para(f"Result: {outcome} ({_consistency_numbers(result)})."))
    if not c.passed:
        out.append(
            Para(
                "When the test fails, the verdict was computed with a model that does not fit "
                "these data: the matrices, the sample time, the noise covariances, `y_offset` or "
                "the channels chosen as measurements are not those of the loop that was logged.",
                "warning",
            )
        )
    if images is not None:
        out += [i for i in images if i.file_name.endswith("-consistency.png")]
    return out


_REPLAY_TEXT = (
    "The log has the actuator signal: the controller's replica, run on the logged `y`, must "
    "reproduce it, `u = Cc x̂c + Dc (y − y0)`, over the last samples; a model whose relative "
    "error there exceeds the bound does not fit."
)


def _consistency_numbers(result: AuditResult) -> str:
    c = result.consistency
    rep = c.actuator_replay
    if rep is not None and (rep.passed is False or c.method == "actuator-replay"):
        r = rep.relative_error
        err = "diverged" if r is not None and not math.isfinite(r) else f"{num(r, '.3g')}"
        return (
            f"replay of the logged u: relative error {err} over {rep.samples} samples, "
            f"bound {rep.threshold:g}"
        )
    if c.method == "nis-chi2" and c.statistic is not None:
        return (
            f"NIS sum {c.statistic:.6g} for {c.dof} degrees of freedom, mean NIS {num(c.mean_nis)} "
            f"for {result.model.controller.n_y} expected, p = {num(c.p_value, '.3g')}, "
            f"α = {ALPHA:g}"
        )
    if c.statistic is not None:
        return f"relative residual {c.statistic:.3g} over {c.samples} samples"
    return "no data"


def _damage(result: AuditResult) -> list[Block]:
    log = result.log
    d = log.damage
    out: list[Block] = [Heading(2, "Damage and gaps")]
    if not d.damaged and not log.missing_samples:
        chunks = f"all {d.chunks_total} chunks read, " if d.chunks_total is not None else ""
        out.append(Para(f"The log is intact: {chunks}no sample missing."))
    else:
        rows = (
            ("chunks in the file", num(d.chunks_total)),
            ("chunks lost", str(d.chunks_lost)),
            ("CRC failures", str(d.crc_failures)),
            ("truncated", _yes(d.truncated)),
            ("summary section intact", _yes(d.summary_intact)),
            ("samples missing", f"{log.missing_samples} of {log.samples}"),
            ("samples with NaN/inf values", str(d.nonfinite_samples)),
        )
        out.append(Table(("", ""), rows))
        ts = log.sample_time
        if d.missing_ranges:
            items = [
                f"k = {a} … {b - 1} ({a * ts:g} s … {(b - 1) * ts:g} s): {b - a} sample(s)"
                for a, b in d.missing_ranges[:MAX_RANGES]
            ]
            if len(d.missing_ranges) > MAX_RANGES:
                items.append(f"… and {len(d.missing_ranges) - MAX_RANGES} more ranges")
            out += [Para("Missing sample ranges:"), Bullets(tuple(items))]
        out.append(
            Para(
                "Across a gap the kalman and the observer only predict (no measurement), the "
                "replica assumes a zero deviation; their errors grow there and recover after it."
            )
        )
    if d.notes:
        out += [Para("Reader notes:"), Bullets(tuple(d.notes))]
    return out


def _about(result: AuditResult) -> list[Block]:
    log = result.log
    rows = [
        ("log", f"`{result.log_path}`"),
        ("model", f"{result.model.name or 'unnamed'} (from {result.model_source})"),
        ("sample time", f"{log.sample_time:g} s (from {log.sample_time_source})"),
        ("start of the grid", f"{log.t0_ns} ns log time"),
    ]
    rows += [
        (
            s.role.replace("_", " "),
            f"`{s.topic}:{s.field}` ({s.width} values, {s.messages} messages"
            + (
                ", the field chosen from its schema"
                if s.field_inferred and s.field != "data"
                else ""
            )
            + ")"
            + _components(s),
        )
        for s in log.sources
    ]
    recorder = recorder_line(log.metadata)
    if recorder is not None:
        rows.append(("recorder", recorder))
    if log.time_jitter is not None and log.time_jitter.clock != "log":
        j = log.time_jitter
        rows.append(
            ("clock", f"{j.clock} time; jitter {j.rms_s:.3g} s rms, {j.max_s:.3g} s at most")
        )
    out: list[Block] = [Heading(2, "About this audit"), Table(("item", "value"), tuple(rows))]
    channels = channel_rows(log.sources, log.sample_time)
    if channels:
        out += [
            Para(
                "Each channel at its own rate (the median interval between its messages), "
                "brought onto the grid by its rule; a dropout (an interval longer than 1.5 "
                "times its regular one) leaves its grid points without a value, never bridged:"
            ),
            Table(
                ("channel", "role", "onto the grid", "rate", "jitter", "dropouts", "missing"),
                tuple(channels),
            ),
        ]
    return out


def _components(s: SourceInfo) -> str:
    """``: h1 [cm], h3 [cm]`` when the source's components have names of their own."""
    if len(s.labels) != s.width or all(re.fullmatch(r"\w+\[\d+\]", n) for n in s.labels):
        return ""
    units = s.units if len(s.units) == s.width else ("",) * s.width
    named = [
        f"{n} [{u}]" if u and not n.endswith("]") else n
        for n, u in zip(s.labels, units, strict=True)
    ]
    return ": " + ", ".join(named)


def _figures(result: AuditResult) -> list[tuple[str, str, str, bytes]]:
    from confaudit.outputs.report import plots as report_plots

    figs: list[tuple[str, str, str, bytes]] = []
    for name, f in result.estimators.items():
        band = " with its theoretical band" if f.has_band else ""
        cap = (
            f"The {name} estimator: {report_plots.describe(result, name)}. Top: the norm of "
            "the error on a log scale against time on a log scale; where the trace reaches the rounding line the listener knows the "
            f"controller state exactly. Bottom: each component{band}."
        )
        if f.diverged:
            cap = f"The {name} estimator diverged: its error up to the overflow."
        figs.append(
            (name, f"{name} estimator error", cap, report_plots.estimator_png(result, name))
        )
    figs.append(
        (
            "measurements",
            "measurements",
            "The measurements y the listener hears (grey: missing samples).",
            report_plots.measurements_png(result),
        )
    )
    nis = report_plots.consistency_png(result)
    if nis is not None:
        figs.append(
            (
                "consistency",
                "consistency test",
                "Running mean NIS of the kalman; the model fits while it stays in the shaded "
                "interval (the test uses its last value).",
                nis,
            )
        )
    return figs


# --- formatting -----------------------------------------------------------------------------

_VERDICT_MEANING = {
    Verdict.LEAKS: "Σc(k) → 0 exponentially: the state leaks",
    Verdict.LEAKS_SLOWLY: "Σc(k) → 0, not exponentially (a controller mode on the unit circle)",
    Verdict.PARTIAL: "Σc∞ ≠ 0 but small (residual ratio below min_residual)",
    Verdict.CONFIDENTIAL: "Σc∞ stays large: the state stays confidential",
    Verdict.UNKNOWN: "no plant model and ρ(Ac) ≥ 1: no verdict possible",
}


def _yes(b: bool) -> str:
    return "yes" if b else "no"


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %"
