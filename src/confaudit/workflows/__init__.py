"""Files in, files out: the audits of logs, recordings, imports, identification, batches
and the demo, each built from the layers below (model, maths, logs, audit, outputs).

:func:`record` is imported on first use (PEP 562): an audit never loads the log writers.
"""

from typing import TYPE_CHECKING

from confaudit.workflows.audit_file import (
    Selection,
    audit_file,
    load_audit_model,
)

if TYPE_CHECKING:
    from confaudit.workflows.record import record

__all__ = [
    "Selection",
    "audit_file",
    "load_audit_model",
    "record",
]


def __getattr__(name: str) -> object:
    """``record``, imported from :mod:`confaudit.workflows.record` on first use."""
    if name == "record":
        from confaudit.workflows.record import record

        return record
    raise AttributeError(f"module 'confaudit.workflows' has no attribute {name!r}")
