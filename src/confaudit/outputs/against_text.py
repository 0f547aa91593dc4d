"""Plain text of ``confaudit defend --against``: the design, or the certificate and the
options that remain (no I/O)."""

from __future__ import annotations

from confaudit.maths.defence.against import AgainstResult, AgainstRun
from confaudit.maths.defence.sdp import CVXPY_NAME
from confaudit.maths.defence.tapped import Certificate, Noise
from confaudit.maths.exposure import TapSet
from confaudit.outputs._format import num


def _taps(t: TapSet) -> str:
    parts = [f"y[{i}]" for i in t[0]] + [f"u[{i}]" for i in t[1]]
    return ", ".join(parts) if parts else "nothing"


def certificate_text(cert: Certificate) -> list[str]:
    """The rank argument, in words."""
    rows = ", ".join([f"y[{i}]" for i in cert.sensors] + [f"u[{i}]" for i in cert.actuators])
    return [
        f"no controller-state noise can protect xc against the {cert.access.label()}:",
        f"  the tapped rows {rows or '(none)'} carry noise-free combinations N m = N H z "
        "(N L_v = 0); Sigma_nu changes neither H nor the noise of m,",
        f"  and rank [N H; E_c] = rank N H = {cert.known_rank}: xc (n_c = {cert.n_c}) is a "
        "linear function of what these rows reveal exactly at every step,",
        f"  so the attacker's error on xc is 0 whatever Sigma_nu is "
        f"(rank of the xc part: {cert.controller_rank} of {cert.n_c}).",
    ]


def design_text(r: AgainstResult) -> list[str]:
    """The design, its cost and its verification."""
    s = r.sdp
    what = (
        "Sigma_nu (controller-state noise)"
        if r.noise is Noise.CONTROLLER
        else ("Sigma_eta (noise added to the actuator command u)")
    )
    cost = "tr dSigma0" if r.noise is Noise.CONTROLLER else "E|x|^2 increase (tr dSigma0_xx)"
    out = [
        f"design against the {r.access.label()}: maximise its error ({r.objective}) "
        f"under {cost} <= {num(r.options.gamma_p, '.6g')}",
        f"  solver {CVXPY_NAME[s.solver]}: {s.status}"
        + (f" in {s.iterations} iterations" if s.iterations is not None else "")
        + f", LMI residual {s.lmi_residual:.1e}",
        f"  {what}, eigenvalues " + "  ".join(num(float(v), ".4g") for v in r.V_eigenvalues[::-1]),
        f"  attacker's error: {r.error_before:.6g} -> {r.error_after:.6g}",
    ]
    if r.paper_error is not None:
        out.append(f"  (the paper's design at this budget leaves it {r.paper_error:.6g})")
    out += [
        f"  cost {cost} = {r.cost:.6g}; E|x|^2 {r.plant_state_trace[0]:.6g} -> "
        f"{r.plant_state_trace[1]:.6g}, E|xc|^2 {r.controller_state_trace[0]:.6g} -> "
        f"{r.controller_state_trace[1]:.6g}",
        f"  verification: SDP {r.error_sdp:.12g}, tap recursion {r.error_check:.12g}, "
        f"rel. diff {r.rel_diff:.1e}",
    ]
    out += [f"  note: {n}" for n in r.notes]
    return out


def against_text(run: AgainstRun, title: str | None = None) -> str:
    """The whole report of one ``defend --against`` run."""
    out = [title] if title else []
    if run.impossible:
        out += certificate_text(run.certificate)
        out.append("what does help:")
        if run.protect:
            sets = "; ".join(_taps(t) for t in run.protect)
            out.append(
                f"  protect (encrypt or isolate) one of the minimal sets: {sets} "
                "(cost: the channel protection, none in plant performance)"
            )
        if run.actuator_option is not None:
            out += ["  actuator noise u + eta:"]
            out += ["    " + line for line in design_text(run.actuator_option)]
        elif run.actuator_refusal:
            out.append(f"  actuator noise: {run.actuator_refusal}")
    if run.result is not None:
        out += design_text(run.result)
    if run.sweep:
        out.append("trade-off (attacker's error vs budget):")
        out.append(f"{'gamma_p':>12}  {'this design':>13}  {'paper design':>13}  {'cost':>12}")
        for r in run.sweep:
            paper = "n/a" if r.paper_error is None else f"{r.paper_error:.6g}"
            out.append(
                f"{r.options.gamma_p:>12.6g}  {r.error_after:>13.6g}  {paper:>13}  {r.cost:>12.6g}"
            )
    return "\n".join(out)
