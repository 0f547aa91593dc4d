"""The demo's section beyond the paper: which channels, which estimate.

The paper judges one attacker: every sensor, no actuator, the one-step predictor. Here:
the exposure of K_S, K_U, K_I and the two defended K_S to a predictor and to a filter
(every tap set, one figure), the facts of the bundled models recomputed, with the
smoother's reconstruction of K_U from the sensors alone as the headline, and two of the
demo's logs audited by stronger attackers (K_U with one actuator tapped; the
``gamma_p = 10`` loop by a filter tapping actuator 2); then the fix: K_S's noise designed
against that filter (:mod:`confaudit.maths.defence.against`), and what K_U's recording is
worth at the present.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from confaudit import _atomic
from confaudit.audit.core import AuditOptions
from confaudit.maths.access import Access, AccessRequest, Estimate
from confaudit.maths.attackers import ZERO_RTOL, Attackers
from confaudit.maths.defence.against import NoNoiseHelps, design_against, past_to_present
from confaudit.maths.defence.design import DefenceOptions
from confaudit.maths.estimators.registry import KALMAN
from confaudit.maths.exposure import Exposure, exposure
from confaudit.maths.theory import TheoryOptions, Verdict
from confaudit.model.records import Model
from confaudit.outputs._format import num
from confaudit.outputs.exposure_plot import exposure_panels_png
from confaudit.outputs.report.render import Block, Heading, Image, Para, Table
from confaudit.workflows.audit_file import audit_file
from confaudit.workflows.audit_outputs import AuditOutputs, write_audit_outputs

BOTH = (0, 1)
#: The smoother's lags of the headline (expected: about 0.34, 0.013 and 1e-7).
LAGS = (1, 5, 20)


@dataclass(frozen=True)
class Fact:
    """One line of the table: the stated expectation, what confaudit computes."""

    what: str
    claim: str
    ours: str
    holds: bool


@dataclass(frozen=True, eq=False)
class Beyond:
    facts: tuple[Fact, ...]
    exposures: dict[str, dict[str, Exposure]]
    figure: Path
    audits: tuple[Path, ...]
    fix: str = ""

    @property
    def holds(self) -> bool:
        return all(f.holds for f in self.facts)


def _facts(models: dict[str, Model], opt: TheoryOptions) -> list[Fact]:
    out: list[Fact] = []
    for key, name in (("KU", "K_U"), ("KI", "K_I")):
        judge = Attackers(models[key], opt)
        paper = judge.paper.verdict
        for act in (0, 1):
            r = judge.judge(Access(BOTH, (act,)), store_diag=True)
            trace = r.sequence.trace_c if r.sequence is not None else None
            at10 = float(trace[min(10, trace.shape[0] - 1)]) if trace is not None else float("nan")
            ok = r.verdict is Verdict.LEAKS and (key != "KU" or abs(at10) < 1e-12)
            out.append(
                Fact(
                    f"{name} ({paper} for the paper's attacker), every sensor + u[{act}], predictor",
                    "leaks"
                    + (", tr Σc below 1e-12 within 10 steps" if key == "KU" else ", exponentially"),
                    f"{r.verdict} ({r.convergence}), tr Σc(10) = {at10:.2g}, leak time {r.leak_time}",
                    ok,
                )
            )
    d10 = Attackers(models["KS-10"], opt)
    preds = [d10.judge(Access(BOTH, t)).attacker_error_trace or 0.0 for t in ((), (0,), (1,), BOTH)]
    out.append(
        Fact(
            "K_S defended at γp = 10: predictor on every sensor, any actuator rows",
            "error between 9.6 and 10 (10.0 with no actuator)",
            ", ".join(f"{v:.4g}" for v in preds) + " (none, u[0], u[1], both)",
            min(preds) >= 9.55 and max(preds) <= 10.05 and round(preds[0], 1) == 10.0,
        )
    )
    f2 = d10.judge(Access(BOTH, (1,), Estimate.FILTER))
    f12 = d10.judge(Access(BOTH, BOTH, Estimate.FILTER))
    out += [
        Fact(
            "K_S defended at γp = 10: filter, every sensor + u[1] ('actuator 2')",
            "about 5e-5",
            f"{num(f2.attacker_error_trace, '.3g')} ({f2.verdict})",
            f2.attacker_error_trace is not None and 3e-5 < f2.attacker_error_trace < 7e-5,
        ),
        Fact(
            "K_S defended at γp = 10: filter, every sensor + both actuators",
            "rounding",
            f"{num(f12.attacker_error_trace, '.2g')} ({f12.verdict})",
            f12.verdict is Verdict.LEAKS,
        ),
    ]
    ku = Attackers(models["KU"], opt)
    smoothed = [
        ku.judge(Access(BOTH, (), Estimate.SMOOTHER, lag)).attacker_error_trace for lag in LAGS
    ]
    out.append(
        Fact(
            "K_U, fixed-lag smoother on the sensors alone (the recording), lag 1 / 5 / 20",
            "0.34 / 0.013 / about 1e-7",
            " / ".join(num(v, ".3g") for v in smoothed),
            smoothed[0] is not None
            and smoothed[1] is not None
            and smoothed[2] is not None
            and round(smoothed[0], 2) == 0.34
            and round(smoothed[1], 3) == 0.013
            and 1e-8 < smoothed[2] < 3e-7,
        ),
    )
    sm10 = d10.judge(Access(BOTH, (), Estimate.SMOOTHER, 50)).attacker_error_trace
    out.append(
        Fact(
            "K_S defended at γp = 10, smoother on the sensors (lag 50)",
            "an error near 10",
            num(sm10, ".4g"),
            sm10 is not None and abs(sm10 - 10.0) < 0.2,
        )
    )
    return out


def _sensors_needed(exposures: dict[str, dict[str, Exposure]]) -> Fact:
    needed = all(
        key[0] == BOTH for e in exposures.values() for key in e["predictor"].minimal_leaking
    )
    filt = sorted(
        {
            name
            for name, e in exposures.items()
            if any(k[0] != BOTH for k in e["filter"].minimal_leaking)
        }
    )
    return Fact(
        "every sensor must be tapped for any leak (all five models)",
        "yes",
        "yes for the predictor"
        + (
            f"; not for the filter ({', '.join(filt)}: the actuator rows alone suffice)"
            if filt
            else ""
        ),
        needed,
    )


def run_beyond(
    models: dict[str, Model],
    logs: dict[str, Path],
    out_dir: Path,
    options: TheoryOptions | None = None,
) -> Beyond:
    """Compute the section into ``out_dir/beyond`` (``models``: KS, KU, KI, KS-0.1, KS-10;
    ``logs``: KU and KS-10, the demo's recordings)."""
    opt = options or TheoryOptions()
    folder = out_dir / "beyond"
    folder.mkdir(parents=True, exist_ok=True)
    exps: dict[str, dict[str, Exposure]] = {}
    for key, m in models.items():
        exps[key] = {
            str(e): exposure(m, e, options=opt) for e in (Estimate.PREDICTOR, Estimate.FILTER)
        }
        doc = {est: e.to_json() for est, e in exps[key].items()}
        _atomic.write_text(folder / f"exposure-{key}.json", json.dumps(doc, indent=2) + "\n")
    panels = [(f"{k}: {est}", e) for k, d in exps.items() for est, e in d.items()]
    figure = out_dir / "figures" / "beyond-exposure.png"
    _atomic.write_bytes(figure, exposure_panels_png(panels, ncols=2))
    facts = [*_facts(models, opt), _sensors_needed(exps)]
    audits: list[Path] = []
    for key, stem, request, what in (
        (
            "KU",
            "ku-actuator-0",
            AccessRequest(None, "0"),
            "K_U log, every sensor + u[0], predictor",
        ),
        (
            "KS-10",
            "ks-defended-10-filter-u1",
            AccessRequest(None, "1", "filter"),
            "γp = 10 log, filter, every sensor + u[1]",
        ),
    ):
        res = audit_file(logs[key], options=AuditOptions(theory=opt, access=request))
        outs = AuditOutputs.beside(folder / stem, json=True, report="html", rrd=False)
        written = write_audit_outputs(res, outs)
        audits += [p for p in (written.json, *written.report) if p is not None]
        kal = res.estimators[KALMAN]
        rel = kal.summary.relative_final_error
        rms = kal.summary.final_error_rms
        limit = res.theory.attacker_error_trace
        if res.theory.verdict is Verdict.LEAKS:
            facts.append(
                Fact(
                    what,
                    # rounding, amplified along directions known only through several
                    # samples of noise-free rows (docs/attackers.md, "Rows known exactly")
                    "measured error near zero (relative < 1e-5)",
                    f"relative final error {num(rel, '.2g')}",
                    rel is not None and rel < 1e-5,
                )
            )
        else:
            ms = None if rms is None else rms**2
            facts.append(
                Fact(
                    what,
                    f"measured error as the theory's {num(limit, '.3g')}",
                    f"final mean square error {num(ms, '.3g')} (last 10 %)",
                    ms is not None and limit is not None and abs(ms - limit) < 0.3 * limit,
                )
            )
    fix_facts, fix = _fix(models, opt)
    facts += fix_facts
    return Beyond(tuple(facts), exps, figure, tuple(audits), fix)


def _fix(models: dict[str, Model], opt: TheoryOptions) -> tuple[list[Fact], str]:
    """The fix: K_S designed against the filter on every sensor + u[1] at gamma_p = 10
    (or the certificate and the channel to protect), and what K_U's recording is worth."""
    gamma = 10.0
    access = Access(BOTH, (1,), Estimate.FILTER)
    facts: list[Fact] = []
    try:
        r = design_against(models["KS"], DefenceOptions(gamma_p=gamma, theory=opt), access)
    except NoNoiseHelps as exc:
        rows = ", ".join(f"u[{a}]" for a in exc.certificate.actuators)
        ks = (
            f"No controller-state noise protects K_S against the {access.label()}: its "
            f"noise-free rows {rows} determine xc; protect {rows}."
        )
        facts.append(Fact("K_S vs the filter on every sensor + u[1]", "a design", ks, False))
    else:
        paper = num(r.paper_error, ".3g")
        ks = (
            f"The fix for K_S: designed against the {access.label()} at γp = {gamma:g} "
            f"(tr ΔΣ0 = {r.cost:.4g}), Σν keeps that attacker's error at "
            f"{r.error_after:.4g} (the SDP's {r.error_sdp:.6g}, the tap recursion's "
            f"{r.error_check:.6g}), where the paper's design at the same budget leaves it "
            f"{paper}; E‖x‖² grows from {r.plant_state_trace[0]:.4g} to "
            f"{r.plant_state_trace[1]:.4g}."
        )
        facts.append(
            Fact(
                f"K_S designed against the filter on every sensor + u[1], γp = {gamma:g}",
                "an error near γp, verified by the tap recursion",
                f"{r.error_after:.4g} (paper's design: {paper}; rel. diff {r.rel_diff:.1e})",
                r.rel_diff <= r.options.rtol and r.error_after > 0.5 * gamma,
            )
        )
    p = past_to_present(models["KU"], ZERO_RTOL, opt.horizon)
    if p.lag is None or p.present_error is None:
        ku = "K_U: the smoother on the sensors does not reconstruct xc within lag 200."
        facts.append(Fact("K_U, the recording", "a lag", "none up to 200", False))
        return facts, ks + " " + ku
    ku = (
        f"K_U: the smoother on every sensor reconstructs the past controller state at lag "
        f"{p.lag} (error {p.smoother_error:.2g}, at most {ZERO_RTOL:g} of the prior "
        f"{p.prior:.4g}); carried to the present, xc(k+L) = Ac^L xc(k) + (known terms), that "
        f"error is amplified by ‖Ac^L‖² = {p.amplification:.3g} (ρ(Ac) = {p.rho:.4g}) to "
        f"{p.present_error:.4g}, no better than a real-time filter's {p.filter_error:.4g}. "
        "Threat model under which the unstable controller still protects: the secret is the "
        "present controller state and the listener hears the sensors only, in real time or "
        "from a recording; it does not protect the past state from whoever holds the "
        "recording, nor anything from a listener on an actuator link (see above)."
    )
    facts.append(
        Fact(
            "K_U, smoother on the sensors: the past vs the present",
            "the past reconstructed; worth no more than a filter now",
            f"lag {p.lag}: past error {p.smoother_error:.2g}, present {p.present_error:.4g} "
            f"vs filter {p.filter_error:.4g}",
            p.present_error >= p.filter_error * (1 - 1e-6),
        )
    )
    return facts, ks + " " + ku


def facts_table(b: Beyond) -> Table:
    return Table(
        ("case", "the claim", "confaudit", "holds"),
        tuple((f.what, f.claim, f.ours, "yes" if f.holds else "**NO**") for f in b.facts),
    )


def facts_text(b: Beyond) -> str:
    """The facts, one line each (what ``confaudit demo`` prints)."""
    lines = [
        f"  {'ok' if f.holds else 'NO'}  {f.what}: {f.ours} (claim: {f.claim})" for f in b.facts
    ]
    if b.fix:
        lines.append(f"  {b.fix}")
    return "\n".join(lines)


def _fix_blocks(b: Beyond) -> list[Block]:
    return [Heading(3, "The fix"), Para(b.fix)] if b.fix else []


def beyond_blocks(b: Beyond, figure_src: str) -> list[Block]:
    """The section, as report blocks (the figure referred to as ``figure_src``)."""
    return [
        Heading(2, "Beyond the paper: which channels, which estimate"),
        Para(
            "The paper's attacker hears every sensor, no actuator, and predicts. An auditor "
            "must also ask about an attacker who taps an actuator link, one who filters (uses "
            "the current sample too), and anyone who holds the recording (a fixed-lag "
            "smoother). The headline: from the sensors alone, the recording reconstructs "
            "K_U's controller state — the unstable-controller defence of Section 4.2 holds "
            "only against causal listeners, while the noise-injection defence still leaves "
            "the smoother an error near 10."
        ),
        facts_table(b),
        Image(
            figure_src,
            "exposure of the five loops",
            "Exposure to a predictor (left) and a filter (right), rows the tapped sensors, "
            "columns the tapped actuators, colour the limiting error as a fraction of the "
            f"prior, × a leaking tap set (tr Σc∞ ≤ {ZERO_RTOL:g} × prior counts as zero). "
            "KS-0.1 and KS-10 are K_S with the designed noise.",
            b"",
        ),
        *_fix_blocks(b),
    ]
