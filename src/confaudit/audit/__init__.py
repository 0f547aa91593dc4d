"""The audit of one log: the theory beside what the log shows. Here the mathematics
(:mod:`confaudit.maths`) meets a log on its sample grid (:mod:`confaudit.logs`); the result
is what every output renders.
"""

from confaudit.audit.core import (
    AuditOptions,
    AuditResult,
    EstimatorFinding,
    audit,
)

__all__ = [
    "AuditOptions",
    "AuditResult",
    "EstimatorFinding",
    "audit",
]
