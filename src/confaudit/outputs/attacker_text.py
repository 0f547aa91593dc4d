"""The attacker in words: who was judged, and which stronger attackers change the verdict."""

from __future__ import annotations

from confaudit.maths.stronger import StrongerAttackers
from confaudit.maths.theory import TheoryResult


def attacker_line(result: TheoryResult, names: tuple[tuple[str, ...], tuple[str, ...]]) -> str:
    """``attacker: predictor on y[0,1] (the paper's, Assumptions 4-5)`` and the basis."""
    a = result.access
    if a is None:
        return "attacker: the paper's (every sensor, no actuator, predictor)"
    label = a.label(*names)
    if result.basis == "theorem":
        return f"attacker: {label} (the paper's: Assumptions 4-5; the theorems decide)"
    return (
        f"attacker: {label} (beyond the paper's Assumptions 4-5: the verdict is numerical, "
        "docs/attackers.md)"
    )


def stronger_lines(stronger: StrongerAttackers) -> list[str]:
    """Each stronger attacker's verdict, then the warning (if any)."""
    if not stronger.attackers:
        return []
    lines = ["  stronger attackers:"]
    for a in stronger.attackers:
        mark = "  <- changes the verdict" if a.changes_verdict else ""
        ratio = "" if a.residual_ratio is None else f", error/prior {a.residual_ratio:.3g}"
        lines.append(
            f"    {a.access.label(stronger.sensor_names, stronger.actuator_names):<44} "
            f"{a.verdict}{ratio}{mark}"
        )
    if stronger.warning:
        lines.append(stronger.warning)
    return lines
