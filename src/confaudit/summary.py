"""Plain-text summary of a verdict, for ``confaudit check`` (no I/O here).

Besides the numbers it says what Section 4.2 of the paper says about the two
controllers that resist the attack: an unstable one (confidential, at a price) and
a marginal one (the leak is slow but real, Proposition 3).
"""

from __future__ import annotations

from confaudit.theory import TheoryResult, Verdict

_SENTENCE = {
    Verdict.LEAKS: "LEAKS: a listener on the sensor channel reconstructs the controller state "
    "exactly, exponentially fast.",
    Verdict.LEAKS_SLOWLY: "LEAKS SLOWLY: the listener's error tends to zero, but not "
    "exponentially (a controller mode on the unit circle).",
    Verdict.PARTIAL: "PARTIAL: the listener never reconstructs the controller state exactly, "
    "but gets close.",
    Verdict.CONFIDENTIAL: "CONFIDENTIAL: the listener's error on the controller state stays large.",
    Verdict.UNKNOWN: "UNKNOWN: the model does not allow a verdict.",
}


def _num(x: float | None, fmt: str = ".4g") -> str:
    return "n/a" if x is None else format(x, fmt)


def text_summary(
    result: TheoryResult, title: str | None = None, sample_time: float | None = None
) -> str:
    """A short human summary: verdict, spectral radii, leak time, assumptions, advice."""
    r = result
    lines = []
    if title:
        lines.append(title)
    lines.append(_SENTENCE[r.verdict])
    lines.append(f"  controller spectral radius rho(Ac)   {r.controller_spectral_radius:.6g}")
    lines.append(
        f"  closed-loop spectral radius rho(Az') {_num(r.closed_loop_spectral_radius, '.6g')}"
    )
    if r.leak_time is not None:
        when = f"{r.leak_time} samples"
        if sample_time is not None:
            when += f" ({r.leak_time * sample_time:g} s)"
        lines.append(f"  leak time (error <= {r.options.epsilon:g} x prior) {when}")
    else:
        lines.append(f"  leak time: not within {r.options.horizon} samples")
    lines.append(
        f"  attacker error trace / prior trace   {_num(r.attacker_error_trace)}"
        f" / {_num(r.prior_trace)}  (ratio {_num(r.residual_ratio)})"
    )
    lines.append(
        f"  perfectly estimable (Corollary 1)    {'yes' if r.perfectly_estimable else 'no'}"
    )
    lines.append("  assumptions:")
    for name, ok in r.assumptions.items():
        mark = "n/a" if ok is None else ("holds" if ok else "VIOLATED")
        lines.append(f"    {name:<38} {mark}")
    lines.extend(f"  note: {n}" for n in r.notes)
    tol = r.options.unit_circle_tol
    if r.controller_spectral_radius > 1.0 + tol:
        lines += [
            "  The controller is unstable, and that is what keeps its state confidential",
            "  (Section 4.2). The price: a larger sensitivity integral (Bode) than a stable",
            "  controller needs, and an unstable open loop if the feedback is ever broken.",
            "  Prefer noise injection (confaudit defend) unless the plant needs an unstable",
            "  controller anyway.",
        ]
    elif abs(r.controller_spectral_radius - 1.0) <= tol and r.perfectly_estimable:
        lines += [
            "  A controller mode on the unit circle only slows the listener down: the error",
            "  still tends to zero (Proposition 3). This is not a defence.",
        ]
    return "\n".join(lines)
