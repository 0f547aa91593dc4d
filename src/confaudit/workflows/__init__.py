"""Files in, files out: the audits of logs, recordings, imports, identification, batches
and the demo, each built from the layers below (model, maths, logs, audit, outputs).
"""

from confaudit.workflows.audit_file import (
    Selection,
    audit_file,
    load_audit_model,
)
from confaudit.workflows.record import (
    record,
)

__all__ = [
    "Selection",
    "audit_file",
    "load_audit_model",
    "record",
]
