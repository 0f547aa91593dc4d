"""Array files (:mod:`confaudit.logs.arrayfiles`: ``.mat``, ``.npz``, ``.csv``): named
arrays without topics or times, which ``confaudit import`` turns into an MCAP log."""

from __future__ import annotations

from confaudit.logs.arrayfiles import EXTENSIONS, read_array_file
from confaudit.logs.sources.base import LogFormat

FORMAT = LogFormat(
    name="arrays",
    description=f"array files ({', '.join(EXTENSIONS)}) through confaudit import",
    suffixes=tuple(EXTENSIONS),
    arrays=read_array_file,
)
