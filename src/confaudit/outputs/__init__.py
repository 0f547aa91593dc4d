"""What people read: the text summaries (:mod:`.text`), the report (:mod:`.report`,
Markdown with PNG plots or one HTML page) and the Rerun recording (:mod:`.rrd`). Rendering
only: the numbers come from the audit and the theory.
"""

from confaudit.outputs.text import (
    audit_summary,
    leak_sentence,
    text_summary,
)

__all__ = [
    "audit_summary",
    "leak_sentence",
    "text_summary",
]
