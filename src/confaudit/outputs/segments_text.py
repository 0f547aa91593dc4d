"""The text of a segmented log: where the loop is not the model, and a log that cannot answer."""

from __future__ import annotations

from confaudit.audit.segmented import CannotAnswer
from confaudit.maths.segments import Segmentation
from confaudit.outputs._format import count


def segments_lines(seg: Segmentation) -> list[str]:
    """Lines under the verdict: the audited segment and what was left out (none when the
    whole log follows the model)."""
    if seg.whole_log:
        return []
    ts = seg.sample_time
    lines = []
    if seg.audited is not None:
        a, b = seg.audited
        lines.append(
            f"  segments: audited samples {a} to {b - 1} ({a * ts:g} s to {(b - 1) * ts:g} s) "
            f"of {seg.samples}, the longest where the loop follows the model"
        )
    for kind, n in seg.counts().items():
        if not n:
            continue
        runs = [e for e in seg.excluded if e.kind == kind]
        where = ", ".join(f"{e.start * ts:g}-{(e.stop - 1) * ts:g} s" for e in runs[:4])
        more = f" and {len(runs) - 4} more" if len(runs) > 4 else ""
        why = {
            "inactive": f"not active by {seg.active_flag}",
            "saturated": "u at a limit "
            + ("of the model file" if seg.limits_from == "model" else "(a constant extreme)"),
            "constant": "u held constant",
        }[kind]
        lines.append(f"  not the model: {count(n, 'sample')} {kind} ({why}) at {where}{more}")
    return lines


def cannot_answer_summary(result: CannotAnswer) -> str:
    """What ``confaudit audit`` prints for a log that cannot answer."""
    seg = result.segments
    head = (
        f"{result.log_path}: {seg.samples} samples at Ts = {seg.sample_time:g} s "
        f"(model: {result.model.name or 'unnamed'}, from {result.model_source})"
    )
    verdict = (
        f"verdict: {result.verdict}. This log cannot say whether the controller state leaks: "
        f"{result.reason}."
    )
    return "\n".join([head, verdict, *segments_lines(seg)])
