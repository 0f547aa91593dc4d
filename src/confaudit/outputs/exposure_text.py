"""The exposure of a loop in words: what leaks, what to protect (``confaudit exposure``)."""

from __future__ import annotations

from collections.abc import Sequence

from confaudit.maths.access import Access, Estimate
from confaudit.maths.exposure import Exposure, TapSet
from confaudit.maths.theory import Verdict
from confaudit.outputs._format import count, num


def taps_label(exp: Exposure, key: TapSet) -> str:
    """``y[0], u[1]`` (or the model's channel names); ``no channel`` when empty."""
    s, a = key
    parts = [_name("y", i, exp.sensor_names) for i in s]
    parts += [_name("u", j, exp.actuator_names) for j in a]
    return ", ".join(parts) if parts else "no channel"


def _name(symbol: str, i: int, names: Sequence[str]) -> str:
    return names[i] if i < len(names) else f"{symbol}[{i}]"


def attacker_label(exp: Exposure) -> str:
    if exp.estimate is Estimate.SMOOTHER:
        return f"fixed-lag smoother (lag {exp.lag})"
    return str(exp.estimate)


def protect_sentence(exp: Exposure) -> str:
    """The one sentence an auditor acts on."""
    who = f"a {attacker_label(exp)}"
    if not exp.anything_leaks:
        worst = min(
            (r.residual_ratio for r in exp.rows if r.residual_ratio is not None), default=None
        )
        tail = (
            f" (the best tap set still leaves {num(100 * worst, '.3g')} % of the prior error)"
            if worst is not None
            else ""
        )
        return f"No tap set leaks x_c to {who}: no channel needs protecting against it{tail}."
    # smallest first; among equals, sensor sets before actuator sets
    options = sorted(exp.minimal_protect, key=lambda k: (len(k[0]) + len(k[1]), k[1], k[0]))
    sets = "; ".join("{" + taps_label(exp, k) + "}" for k in options)
    unknown = any(r.verdict is Verdict.UNKNOWN for r in exp.rows)
    caveat = (
        " Tap sets the model cannot judge (verdict unknown: no plant model for an untapped "
        "channel) count as not leaking here."
        if unknown
        else ""
    )
    return (
        f"Against {who}, protect (encrypt, or keep off the network) every channel of at "
        f"least one of these sets: {sets}. Then tapping all other channels does not leak x_c."
        + caveat
    )


def judged_sentence(exp: Exposure) -> str:
    """How many tap sets were judged, out of ``2^(p+m)``, and how they were chosen."""
    n = exp.n_sensors + exp.n_actuators
    if exp.search == "enumeration":
        return f"every one of the 2^{n} = {exp.tap_sets:,} tap sets judged (enumeration)."
    leaking = sum(r.leaks for r in exp.rows)
    tail = (
        f"; {exp.inconsistent_sets} judged tap set(s) disagree with the minimal sets "
        "(a marginal verdict): read with care"
        if exp.inconsistent_sets
        else ""
    )
    return (
        f"lattice search judged {exp.sets_judged:,} of the 2^{n} = {exp.tap_sets:,} tap "
        f"sets ({leaking} of them leak x_c){tail}."
    )


def exposure_summary(exposures: Sequence[Exposure], title: str | None = None) -> str:
    """What ``confaudit exposure`` prints."""
    lines = [title] if title else []
    for exp in exposures:
        leaking = sum(r.leaks for r in exp.rows)
        if exp.complete:
            lines.append(
                f"{attacker_label(exp)}: {count(len(exp.rows), 'tap set')}, {leaking} leak x_c "
                "(every tap set judged: enumeration)"
            )
        else:
            lines.append(f"{attacker_label(exp)}: {judged_sentence(exp)}")
        if exp.minimal_leaking:
            lines.append("  minimal leaking tap sets:")
            for key in exp.minimal_leaking:
                r = exp.row(*key)
                when = f", leak time {r.leak_time}" if r.leak_time is not None else ""
                lines.append(f"    {taps_label(exp, key):<40} {r.verdict}{when}")
        lines.append("  " + protect_sentence(exp))
        if exp.monotonicity_violations:
            lines.append(
                f"  note: {exp.monotonicity_violations} pair(s) of tap sets break "
                "'more taps never hurt' beyond the tolerance (rounding): read with care"
            )
    return "\n".join(lines)


def access_of(exp: Exposure, key: TapSet) -> Access:
    """The attacker of one row (for a follow-up ``check``)."""
    return Access(key[0], key[1], exp.estimate, exp.lag)
