"""The names of a log's components, as the reader found them, for plots and recordings.

The reader gives each source its component labels and units (the recorder's channel
metadata, or a foreign message's field names; :class:`~confaudit.logs.logdata.SourceInfo`).
Where those are only the reader's numbered defaults (``y[0]``, ``y[1]``), ``None`` is
returned and each output keeps its own numbering.
"""

from __future__ import annotations

import re

from confaudit.logs.logdata import LogData, Role

_NUMBERED = re.compile(r"^\w+\[\d+\]$")


def component_labels(log: LogData, role: Role) -> list[str] | None:
    """``role``'s labels side by side (``"name [unit]"`` where a unit is known and the name
    does not already say it), or ``None`` when they are only numbered defaults."""
    labels: list[str] = []
    informative = False
    for s in log.sources:
        if s.role != role:
            continue
        if len(s.labels) != s.width:
            return None
        units = s.units if len(s.units) == s.width else ("",) * s.width
        for name, unit in zip(s.labels, units, strict=True):
            informative |= not _NUMBERED.match(name)
            labels.append(f"{name} [{unit}]" if unit and not name.rstrip().endswith("]") else name)
    return labels if informative and labels else None
