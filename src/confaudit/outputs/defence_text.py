"""Plain-text reports of a defence design and of a sweep, for ``confaudit defend`` (no I/O)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from confaudit.maths.defence.design import DefenceResult
from confaudit.maths.defence.sdp import CVXPY_NAME
from confaudit.outputs._format import num


def _matrix(M: Any, indent: str) -> list[str]:
    rows = np.asarray(M)
    return [indent + "  ".join(f"{v:12.6g}" for v in row) for row in rows]


def text_report(result: DefenceResult, title: str | None = None) -> str:
    """The design, the attacker's error before/after, the degradation split, the check."""
    r, o, s = result, result.options, result.sdp
    out: list[str] = []
    if title:
        out.append(title)
    objective = (
        "tr of the attacker's whole error (the paper's)"
        if o.objective == "whole"
        else "tr of the attacker's error on xc"
    )
    out.append(f"defence of Proposition 5: maximise {objective}")
    out.append(f"  budget gamma_p = {num(o.gamma_p, '.6g')}, floor gamma_c = {num(o.floor, '.6g')}")
    solver = f"  solver {CVXPY_NAME[s.solver]}: {s.status}"
    if s.iterations is not None:
        solver += f" in {s.iterations} iterations"
    solver += f" ({s.tolerance} tolerances)"
    out.append(solver)
    if s.fallback:
        out.append(f"  (fallback: {s.fallback})")
    out.append("Sigma_nu (the noise the controller adds to its state update):")
    out += _matrix(r.Sigma_nu, "    ")
    eig = "  ".join(num(float(v), ".4g") for v in r.Sigma_nu_eigenvalues[::-1])
    out.append(f"  eigenvalues {eig}  (numerical rank {r.rank} of {r.n_c})")
    out.append("attacker's steady-state error (trace)     before        after")
    for label, block in (
        ("whole state   tr Sigma_inf", False),
        ("controller    tr Sigma_c,inf", True),
    ):
        b, a = r.attacker_error("before", block), r.attacker_error("after", block)
        out.append(f"  {label:<38} {b:>12.6g} {a:>12.6g}")
    out.append(
        f"degradation tr dSigma0 = {num(r.degradation, '.6g')} (budget {num(o.gamma_p, '.6g')})"
    )
    for part in ("plant", "controller"):
        d = r.plant_degradation if part == "plant" else r.controller_degradation
        b, a = r.state_trace("before", part), r.state_trace("after", part)
        what = "x " if part == "plant" else "xc"
        rel = (a - b) / b if b > 0 else float("nan")
        out.append(f"  {part:<10} block {d:>12.6g}   E|{what}|^2 {b:.6g} -> {a:.6g} ({rel:+.3%})")
    out.append("verification (SDP vs recomputation):")
    which = "tr Sigma~_inf" if o.objective == "whole" else "tr Sigma~_c,inf"
    conv = r.riccati_converged_at
    conv_text = "not converged" if conv is None else f"converged at k = {conv}"
    out.append(
        f"  {which:<16} SDP {s.objective:.12g}  Riccati {r.objective:.12g}  "
        f"rel. diff {r.objective_rel_diff:.1e} ({conv_text})"
    )
    out.append(
        f"  {'tr dSigma0':<16} SDP {s.budget:.12g}  Lyapunov {r.degradation:.12g}  "
        f"diff/gamma_p {r.budget_rel_diff:.1e}"
    )
    va, vb = r.verdict_after, r.verdict_before
    ratio = "n/a" if va.residual_ratio is None else f"{va.residual_ratio:.4g}"
    out.append(f"verdict: {vb.verdict} -> {va.verdict} (residual ratio {ratio})")
    out += [f"  note: {n}" for n in r.notes]
    return "\n".join(out)


SWEEP_HEADER = ("gamma_p", "tr Sc_inf", "residual", "tr dS0 plant", "tr dS0 ctrl", "verdict")


def sweep_rows(results: Sequence[DefenceResult]) -> list[dict[str, Any]]:
    """One row per budget: the attacker's residual on ``xc`` and where the budget went."""
    rows = []
    for r in results:
        rows.append(
            {
                "gamma_p": r.options.gamma_p,
                "attacker_error_trace": r.attacker_error("after", True),
                "residual_ratio": r.verdict_after.residual_ratio,
                "plant_degradation": r.plant_degradation,
                "controller_degradation": r.controller_degradation,
                "verdict": str(r.verdict_after.verdict),
            }
        )
    return rows


def sweep_table(results: Sequence[DefenceResult]) -> str:
    """The trade-off table of ``--sweep``."""
    lines = ["  ".join(f"{h:>13}" for h in SWEEP_HEADER)]
    for row in sweep_rows(results):
        ratio = row["residual_ratio"]
        cells = [
            f"{row['gamma_p']:>13.6g}",
            f"{row['attacker_error_trace']:>13.6g}",
            f"{'n/a' if ratio is None else format(ratio, '.6g'):>13}",
            f"{row['plant_degradation']:>13.6g}",
            f"{row['controller_degradation']:>13.6g}",
            f"{row['verdict']:>13}",
        ]
        lines.append("  ".join(cells))
    return "\n".join(lines)
