"""The Rerun ``.rrd`` recording of an audit: entities (:mod:`.entities`), the writer
(:mod:`.write`) and the default blueprint (:mod:`.blueprint`).
"""

from confaudit.outputs.rrd.write import (
    write_rrd,
)

__all__ = [
    "write_rrd",
]
