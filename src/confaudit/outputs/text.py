"""Plain-text summary of a verdict, for ``confaudit check`` (no I/O here).

Besides the numbers it says what Section 4.2 of the paper says about the two
controllers that resist the attack: an unstable one (confidential, at a price) and
a marginal one (the leak is slow but real, Proposition 3).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from confaudit.logs.sources import recorder as recorder_line
from confaudit.maths.findings import ActuatorReplay
from confaudit.maths.reference import SetpointVerdicts
from confaudit.maths.simfit import POOR_FIT
from confaudit.maths.stronger import StrongerAttackers
from confaudit.maths.theory import TheoryResult, Verdict
from confaudit.maths.theory import leak_sentence as leak_sentence
from confaudit.maths.theory import samples_and_seconds as samples_and_seconds
from confaudit.maths.theory import verdict_label as verdict_label
from confaudit.model.channels import channel_names
from confaudit.outputs._format import count, num
from confaudit.outputs.attacker_text import attacker_line, stronger_lines
from confaudit.outputs.channels_text import channel_lines
from confaudit.outputs.segments_text import segments_lines

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult


def text_summary(
    result: TheoryResult,
    title: str | None = None,
    sample_time: float | None = None,
    stronger: StrongerAttackers | None = None,
) -> str:
    """A short human summary: verdict, spectral radii, leak time, assumptions, advice;
    with ``stronger``, the attacker judged and the stronger attackers (their warning
    right below the verdict: no false assurance)."""
    r = result
    lines = []
    if title:
        lines.append(title)
    lines.append(f"{verdict_label(r.verdict)}: {leak_sentence(r, sample_time)}")
    if stronger is not None and stronger.warning:
        lines.append(stronger.warning)
    lines.append(f"  controller spectral radius rho(Ac)   {r.controller_spectral_radius:.6g}")
    lines.append(
        f"  closed-loop spectral radius rho(Az') {num(r.closed_loop_spectral_radius, '.6g')}"
    )
    if r.leak_time is not None:
        when = samples_and_seconds(r.leak_time, sample_time)
        lines.append(f"  leak time (error <= {r.options.epsilon:g} x prior) {when}")
    else:
        lines.append(f"  leak time: not within {r.options.horizon} samples")
    lines.append(
        f"  attacker error trace / prior trace   {num(r.attacker_error_trace)}"
        f" / {num(r.prior_trace)}  (ratio {num(r.residual_ratio)})"
    )
    lines.append(
        f"  perfectly estimable (Corollary 1)    {'yes' if r.perfectly_estimable else 'no'}"
    )
    if r.attacker is not None and not r.attacker.identical:
        lines.append(
            f"  the attacker's own belief            {num(r.attacker.belief_trace)}"
            f"  (its Riccati; its own verdict: {r.attacker.belief_verdict})"
        )
    lines.append("  assumptions:")
    for name, ok in r.assumptions.items():
        mark = "n/a" if ok is None else ("holds" if ok else "VIOLATED")
        lines.append(f"    {name:<38} {mark}")
    lines.extend(f"  note: {n}" for n in r.notes)
    tol = r.options.unit_circle_tol
    hidden = r.verdict in (Verdict.CONFIDENTIAL, Verdict.PARTIAL)
    if r.controller_spectral_radius > 1.0 + tol and hidden:
        lines += [
            "  The controller is unstable, and that is what keeps its state confidential",
            "  (Section 4.2). The price: a larger sensitivity integral (Bode) than a stable",
            "  controller needs, and an unstable open loop if the feedback is ever broken.",
            "  Prefer noise injection (confaudit defend) unless the plant needs an unstable",
            "  controller anyway.",
        ]
        if stronger is not None and stronger.changing:
            lines.append(
                "  And it protects only against the attacker judged: see the stronger "
                "attackers below (a recording, or one more tapped channel)."
            )
    elif abs(r.controller_spectral_radius - 1.0) <= tol and r.perfectly_estimable:
        lines += [
            "  A controller mode on the unit circle only slows the listener down: the error",
            "  still tends to zero (Proposition 3). This is not a defence.",
        ]
    if r.access is not None:
        names = (stronger.sensor_names, stronger.actuator_names) if stronger else ((), ())
        lines.append("  " + attacker_line(r, names))
    if stronger is not None:
        more = stronger_lines(stronger)
        lines += more[:-1] if stronger.warning else more
    return "\n".join(lines)


def setpoint_lines(sv: SetpointVerdicts) -> list[str]:
    """The two setpoint attackers of a model with a ``[reference]`` (``confaudit check``)."""
    what = "a random walk" if sv.random_walk else "its stated model"
    lines = [f"  setpoint r ({count(sv.n_r, 'input')}):"]
    lines.append(
        f"    setpoint known to the attacker     {sv.known.verdict}"
        " (a known input shifts means, not covariances: the verdict above)"
    )
    u = sv.unknown
    if u is None:
        lines.append(f"    setpoint unknown to the attacker   not judged: {sv.why_not}")
        return lines
    tail = "  <- hides the controller state" if sv.hides else ""
    lines.append(
        f"    setpoint unknown to the attacker   {u.verdict} (r as {what}), error/prior "
        f"{num(u.residual_ratio)} (error {num(u.attacker_error_trace)}){tail}"
    )
    return lines


def _replay_error(rep: ActuatorReplay) -> str:
    r = rep.relative_error
    if r is None:
        return "relative error unknown"
    return "diverged" if not math.isfinite(r) else f"relative error {r:.3g}"


def _replay_sentence(rep: ActuatorReplay) -> str:
    """The actuator replay's line of the audit summary."""
    head = f"replay of the logged u by the {rep.estimator}: {_replay_error(rep)}"
    r = rep.relative_error
    if r is None or math.isfinite(r):
        head += f" over the last {count(rep.samples, 'sample')}"
        fits = [f"{v:.1f} %" for v in rep.fit_percent or () if math.isfinite(v)]
        if fits:
            head += f" (fit {', '.join(fits)})"
    if rep.passed is None:
        return (
            f"{head} (not judged: "
            f"rho(Ac) = {rep.controller_spectral_radius:.6g} >= 1, the replica's initial "
            "error need not vanish)"
        )
    return (
        f"{head}, at most "
        f"{rep.threshold:g} and fit at least {POOR_FIT:g} %: "
        f"{'reproduces' if rep.passed else 'does NOT reproduce'} "
        "the logged u"
    )


def _verdict_line(a: AuditResult) -> str:
    """The verdict, marked not trusted when the model does not fit the log: no verdict
    is to be taken from a model that does not reproduce what the loop did."""
    th, c = a.theory, a.consistency
    line = f"verdict: {th.verdict}"
    if c.passed is False:
        rep = c.actuator_replay
        if rep is not None and rep.passed is False:
            why = f"the model does not reproduce the logged u: {_replay_error(rep)}"
            poor = [v for v in rep.fit_percent or () if math.isfinite(v) and v < POOR_FIT]
            if poor:
                why += f", fit {min(poor):.1f} %"
        else:
            why = "the consistency test failed"
        line += (
            f" (NOT TRUSTED: {why}). {leak_sentence(th, a.log.sample_time)} "
            "BUT THE MODEL DOES NOT FIT THIS LOG: this verdict is about the model, not "
            "about the loop that made the log."
        )
        return line
    return f"{line}. {leak_sentence(th, a.log.sample_time)}"


def audit_summary(result: AuditResult) -> str:
    """A short human summary of an audit (what ``confaudit audit`` prints)."""
    a, log, th = result, result.log, result.theory
    lines = [
        f"{a.log_path}: {log.samples} samples at Ts = {log.sample_time:g} s "
        f"(model: {a.model.name or 'unnamed'}, from {a.model_source})",
        _verdict_line(a),
        *([] if a.segments is None else segments_lines(a.segments)),
        *_attacker_line(a),
        f"  rho(Ac) = {th.controller_spectral_radius:.6g}, "
        f"rho(Az') = {num(th.closed_loop_spectral_radius, '.6g')}, "
        f"residual ratio = {num(th.residual_ratio)}",
    ]
    if abs(log.sample_time - a.model.sample_time) > 1e-9 * a.model.sample_time:
        lines.append(
            f"  sample time: audited at the given {log.sample_time:g} s; the model was "
            f"discretised at {a.model.sample_time:g} s"
        )
    lines.append("  " + attacker_line(th, channel_names(a.model)))
    if a.reference is not None:
        held = a.reference.held_samples
        lines.append(
            f"  setpoint r from {a.reference.source}: known to the attacker, removed from the "
            "log (a known input shifts means only)"
            + (f"; {count(held, 'sample')} held the last value" if held else "")
        )
        lines += setpoint_lines(a.reference.verdicts)[1:]
    elif a.model.reference is not None:
        lines.append(
            "  setpoint: the model has a [reference] but the audit was not given the logged "
            "setpoint: the estimators run as if r = 0"
        )
    stronger = th.stronger_attackers
    if isinstance(stronger, StrongerAttackers) and stronger.warning:
        lines.append(stronger.warning)
    c = a.consistency
    if c.passed is None:
        lines.append(
            "  model vs log: not tested ("
            + ("no data" if c.method != "none" else "no test applies")
            + ")"
        )
    elif c.method == "nis-chi2":
        lines.append(
            f"  model vs log: {'consistent' if c.passed else 'INCONSISTENT'} "
            f"(mean NIS {c.mean_nis:.4g} for {_expected(c, result.model.controller.n_y)} "
            f"expected, p = {c.p_value:.3g})"
        )
    elif c.method == "controller-equation":
        lines.append(
            f"  model vs log: controller equation {'holds' if c.passed else 'does NOT hold'} "
            f"(relative residual {c.statistic:.3g})"
        )
    rep = c.actuator_replay
    if rep is not None:
        lines.append("  " + _replay_sentence(rep))
    x = a.cross_check
    if x is not None:
        lines.append(
            f"  cross-check: kalman agrees with {x.implementation} over the first "
            f"{count(x.samples, 'sample')} (largest deviation {x.max_relative_deviation:.2g} "
            f"relative, tolerance {x.tolerance:g})"
        )
    for src in log.sources:
        if src.field_inferred and src.role == "measurement" and src.field != "data":
            lines.append(
                f"  {src.role}: {src.topic}:{src.field} (no field named: the one float field its schema offers)"
            )
    recorder = recorder_line(log.metadata)
    if recorder is not None:
        lines.append(f"  recorder: {recorder}")
    j = log.time_jitter
    if j is not None and (j.clock != "log" or j.max_s > log.sample_time / 100):
        lines.append(
            f"  clock: {j.clock} time; jitter against the grid {j.rms_s:.3g} s rms, "
            f"{j.max_s:.3g} s at most"
        )
    for src in log.sources:
        h = src.header_stamps
        if h is not None and (h.zero or h.repeated):
            lines.append(
                f"  header stamps of {src.topic}: {h.zero} of {h.messages} zero (never set: "
                f"missing), {h.repeated} repeating the one before"
            )
    d = log.damage
    if d.damaged or log.missing_samples:
        lost = f"{d.chunks_lost} chunk(s) lost" if d.damaged else "no damage"
        lines.append(
            f"  damage: {lost}{', truncated' if d.truncated else ''}; "
            f"{log.missing_samples} samples missing in {len(d.missing_ranges)} range(s)"
        )
    if d.dropped_messages or d.off_grid_messages:
        why = [
            f"{n} {what}"
            for n, what in (
                (d.duplicate_messages, "on a grid point already taken"),
                (d.outside_messages, "outside the sample grid"),
                (d.undecodable_messages, "undecodable"),
            )
            if n
        ]
        dropped = f"{count(d.dropped_messages, 'message')} dropped ({', '.join(why)})"
        off = f"{count(d.off_grid_messages, 'message')} more than Ts/4 off their grid point"
        parts = ([dropped] if d.dropped_messages else []) + ([off] if d.off_grid_messages else [])
        lines.append(f"  messages: {'; '.join(parts)}")
    lines += channel_lines(log.sources, log.sample_time)
    for name, f in a.estimators.items():
        s = f.summary
        if f.diverged:
            lines.append(
                f"  {name:<9} diverged at k = {f.diverged_at}: its error grows without bound "
                "(rho(Ac) > 1; Theorem 2)"
            )
        elif s.final_error_rms is not None:
            lines.append(
                f"  {name:<9} final error rms {s.final_error_rms:.4g} "
                f"(relative {num(s.relative_final_error)})"
                + (
                    f", below threshold from k = {f.observed_leak_time}"
                    if f.observed_leak_time is not None
                    else ""
                )
            )
        elif f.actuator_summary is not None and f.actuator_summary.final_error_rms is not None:
            lines.append(
                f"  {name:<9} final actuator-channel error rms {f.actuator_summary.final_error_rms:.4g} "
                f"(relative {num(f.actuator_summary.relative_final_error)})"
            )
        else:
            lines.append(
                f"  {name:<9} ran (the log has no controller state or actuator to compare)"
            )
        if f.computed is not None:
            lines.append(f"  {'':<9} {_computed_text(f.computed.to_json())}")
    return "\n".join(lines)


def _attacker_line(a: AuditResult) -> list[str]:
    j = a.theory.attacker
    if j is None or a.attacker_source is None:
        return []
    return [
        f"  the attacker's estimators come from {j.model_name or 'its model'} "
        f"({a.attacker_source}); it believes: {j.belief_verdict}"
    ]


def _computed_text(doc: dict[str, object]) -> str:
    """The true error of a mismatched attacker's estimator, beside the measured one."""
    if doc["error_bounded"] is False:
        return "computed: the augmented system is unstable, the error grows without bound"
    parts = []
    if doc["computed_final_error_rms"] is not None:
        parts.append(f"error rms {num(doc['computed_final_error_rms'])}")  # type: ignore[arg-type]
    if doc["computed_final_actuator_error_rms"] is not None:
        parts.append(f"actuator-channel error rms {num(doc['computed_final_actuator_error_rms'])}")  # type: ignore[arg-type]
    return "computed (true) " + ", ".join(parts) if parts else "computed: n/a"


def _expected(c: Any, n_y: int) -> str:
    """The mean NIS a consistent model gives: its degrees of freedom per sample."""
    if c.dof is not None and c.samples:
        return format(c.dof / c.samples, ".4g")
    return str(n_y)
