"""The audit report for people: blocks (:mod:`.render`) filled by :mod:`.document`,
with the PNG plots of :mod:`.plots`.
"""

from confaudit.outputs.report.document import (
    report_format,
    verdict_markdown,
    write_report,
)

__all__ = [
    "report_format",
    "verdict_markdown",
    "write_report",
]
