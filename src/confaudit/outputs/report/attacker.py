"""The report's section on a mismatched attacker (``audit --attacker-model``).

What the attacker believes (its own Riccati) beside what is true (the augmented system),
and, per estimator, the error measured on the log beside the one computed for it.
"""

from __future__ import annotations

from confaudit.audit.core import AuditResult
from confaudit.outputs._format import num
from confaudit.outputs.report.render import Block, Heading, Para, Table

#: The assumptions a mismatched attacker adds (docs/mismatch.md).
ATTACKER_ASSUMPTION_TEXT = {
    "attacker_model_exact": "the attacker's model is the true one (Assumption 4's model knowledge)",
    "attacker_closed_loop_stable": "the attacker's own closed loop is stable: its model has the "
    "stationary Σ0 its Kalman filter starts from",
    "attacker_error_bounded": "the augmented system [z; ẑ] is stable: the attacker's true error "
    "stays bounded",
}


def attacker_model_blocks(result: AuditResult) -> list[Block]:
    """The section, or nothing for the paper's attacker."""
    j = result.theory.attacker
    if j is None:
        return []
    out: list[Block] = [
        Heading(2, "The attacker's own model"),
        Para(
            f"The estimators were built from {j.model_name or 'the attacker model'}"
            + (f" ({result.attacker_source})" if result.attacker_source else "")
            + ", the data came from the true model. The verdict above is for the attacker as "
            "it really is: its true error, from the augmented system [z; ẑ]."
            + (" Its model is bit-identical to the true one." if j.identical else "")
        ),
        Table(
            ("", "the attacker believes", "in truth"),
            (
                ("verdict", str(j.belief_verdict), f"**{result.theory.verdict}**"),
                (
                    f"error trace ({j.measure})",
                    num(j.belief_trace),
                    num(result.theory.attacker_error_trace),
                ),
            ),
        ),
    ]
    rows = []
    for name, f in result.estimators.items():
        c = f.computed
        if c is None:
            continue
        doc = c.to_json()
        measured = f.summary.final_error_rms
        act = None if f.actuator_summary is None else f.actuator_summary.final_error_rms
        rows.append(
            (
                name,
                num(measured),
                num(doc["computed_final_error_rms"]),
                num(act),
                num(doc["computed_final_actuator_error_rms"]),
                "yes" if c.bounded else "**no**",
            )
        )
    if rows:
        out += [
            Para(
                "Measured on the log against computed for this log's samples (the mean of "
                "the true tr Cov over the same last samples):"
            ),
            Table(
                (
                    "estimator",
                    "final_error_rms",
                    "computed_final_error_rms",
                    "final_actuator_error_rms",
                    "computed_final_actuator_error_rms",
                    "bounded",
                ),
                tuple(rows),
            ),
        ]
    return out
