"""The answer of a log in which the loop follows the model too little: no verdict.

When the segments where the controller runs as the model says
(:mod:`confaudit.maths.segments`) are too short, nothing in the log can say whether the
controller state leaks: the model's verdict would be about a loop that the log does not
show. :class:`CannotAnswer` is what the audit returns then, in place of an
:class:`~confaudit.audit.core.AuditResult`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from confaudit.logs.logdata import LogInfo
from confaudit.maths.segments import Segmentation
from confaudit.model.records import Model

#: The ``verdict`` of a log that cannot answer.
CANNOT_ANSWER = "cannot-answer"


@dataclass(frozen=True, eq=False)
class CannotAnswer:
    """A log that cannot answer: where it came from, its grid and its segments."""

    log_path: str
    model: Model
    model_source: str
    log: LogInfo
    segments: Segmentation

    @property
    def verdict(self) -> str:
        return CANNOT_ANSWER

    @property
    def reason(self) -> str:
        return self.segments.reason or ""

    def to_json(self) -> dict[str, Any]:
        """The audit JSON of a log that cannot answer (docs/json.md)."""
        log = self.log
        return {
            "verdict": CANNOT_ANSWER,
            "reason": self.reason,
            "log": self.log_path,
            "model": self.model.name,
            "model_source": self.model_source,
            "sample_time": log.sample_time,
            "sample_time_source": log.sample_time_source,
            "t0_ns": log.t0_ns,
            "samples": log.samples,
            "has_controller_state": log.has_xc,
            "has_actuator": log.has_u,
            "segments": self.segments.to_json(),
        }
