"""The work a batch sends to its workers: one log's audit, report and ``.rrd``.

Module-level functions (picklable by reference) that never raise for a bad log: any
failure becomes the ``error`` of the log's JSON document, so one bad log cannot end the
batch. The report and ``.rrd`` writers are imported only when asked for
(:mod:`confaudit.workflows.audit_outputs`).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from confaudit.audit.core import AuditOptions, audit_theory
from confaudit.errors import ConfauditError
from confaudit.maths.access import AccessRequest
from confaudit.maths.theory import TheoryOptions, TheoryResult
from confaudit.model.records import Model
from confaudit.workflows.audit_file import Selection
from confaudit.workflows.audit_outputs import AuditOutputs, write_audit_outputs
from confaudit.workflows.batch.inputs import model_sha256

ReportFormat = Literal["md", "html"]
AnalyseFn = Callable[[Model, TheoryOptions], TheoryResult]


@dataclass(frozen=True)
class AuditTask:
    """One log's work, as shipped to a worker."""

    source: str
    display: str
    name: str
    out_dir: str
    model: tuple[Model, str] | None
    options: AuditOptions
    report: ReportFormat | None
    rrd: bool
    selection: Selection | None = None


def theory_task(
    analyse_fn: AnalyseFn,
    model: Model,
    options: TheoryOptions,
    access: AccessRequest | None = None,
) -> TheoryResult:
    """The model-only part of every audit of ``model`` (computed once per model): the
    paper's analysis by ``analyse_fn``, then the attacker ``access`` names and the
    stronger attackers (:func:`confaudit.audit.core.audit_theory`)."""
    return audit_theory(model, options, access, paper=analyse_fn(model, options))


def audit_task(task: AuditTask, theory: TheoryResult | None) -> dict[str, Any]:
    """Audit one log and write its report/``.rrd``; the JSON document, never an exception.

    Any failure becomes the document's ``error`` (a one-line message): one bad log must
    not end the batch, whatever it raises.
    """
    from confaudit.workflows.audit_file import audit_file

    start = time.perf_counter()
    outputs: dict[str, Any] = {}
    used: str | None = None
    doc: dict[str, Any]
    try:
        result = audit_file(
            task.source,
            model=task.model,
            selection=task.selection,
            options=task.options,
            theory=theory,
        )
    except Exception as exc:
        doc = {"log": task.source, "verdict": None, "error": message(exc)}
        doc["error_type"] = type(exc).__name__
    else:
        doc = {**result.to_json(), "error": None}
        used = model_sha256(result.model)
        out = Path(task.out_dir)
        try:
            written = write_audit_outputs(
                result,
                AuditOutputs.beside(out / task.name, json=False, report=task.report, rrd=task.rrd),
            )
            if written.rrd is not None:
                outputs["rrd"] = written.rrd.name
            if written.report:
                outputs["report"] = [_relative(p, out) for p in written.report]
        except Exception as exc:
            doc["error"] = f"audited, but writing its outputs failed: {message(exc)}"
            doc["error_type"] = type(exc).__name__
    doc["batch"] = {
        "model_sha256": used,
        "outputs": outputs,
        "elapsed_s": round(time.perf_counter() - start, 6),
    }
    return doc


def audit_chunk(tasks: Sequence[AuditTask], theory: TheoryResult | None) -> list[dict[str, Any]]:
    """:func:`audit_task` for logs of one model, which share one copy of its theory."""
    return [audit_task(t, theory) for t in tasks]


def _relative(p: Path | str, root: Path) -> str:
    path = Path(p)
    with contextlib.suppress(ValueError):
        return str(path.resolve().relative_to(root.resolve()))
    return str(path)


def message(exc: BaseException) -> str:
    """One line for a failure: a confaudit error's own message, else its type too."""
    text = " ".join(str(exc).split())
    if isinstance(exc, ConfauditError):
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
