"""The metadata keys an importer adds to a log, and their one textual form.

docs/log-layout.md: a log made by ``confaudit import`` carries, in its ``confaudit``
metadata record, ``source_file`` (the file name the samples came from), ``source_sha256``
(of that file's bytes) and, when the operating point is known, ``y_offset`` -- a JSON
list of floats written by ``repr`` (so it reads back bit for bit), e.g. ``[40.0, 40.0]``.
The writer checks these forms and the reader parses ``y_offset`` with the same function.
No I/O and no mathematics here.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from confaudit._validate import FloatArray
from confaudit.errors import ConfauditError

#: Keys an importer adds to the ``confaudit`` metadata record.
IMPORT_METADATA_KEYS = ("source_file", "source_sha256", "y_offset")
_SHA256 = re.compile(r"[0-9a-f]{64}")


def y_offset_text(values: npt.ArrayLike) -> str:
    """``y_offset`` as the metadata stores it: a JSON list of floats written by ``repr``."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    return "[" + ", ".join(repr(float(v)) for v in flat) + "]"


def parse_y_offset_text(text: str, n_y: int | None, error: type[ConfauditError]) -> FloatArray:
    """The operating point from its metadata text; ``error`` is raised naming the fault."""
    try:
        value = json.loads(text)
    except (ValueError, RecursionError):
        value = None
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(float(v)) for v in value)
    ):
        raise error(f"metadata y_offset: must be a JSON list of finite numbers, got {text!r}")
    if n_y is not None and len(value) != n_y:
        raise error(f"metadata y_offset: has {len(value)} values but y has {n_y} channels")
    out = np.array(value, dtype=np.float64)
    out.setflags(write=False)
    return out


def check_import_metadata(
    metadata: Mapping[str, str], n_y: int | None, error: type[ConfauditError]
) -> None:
    """Raise ``error`` unless the importer keys present in ``metadata`` have their pinned form."""
    sha = metadata.get("source_sha256")
    if sha is not None and not _SHA256.fullmatch(sha):
        raise error("metadata source_sha256: must be 64 lower-case hex digits")
    name = metadata.get("source_file")
    if name is not None and (not name or not name.isprintable()):
        raise error("metadata source_file: must be a non-empty printable file name")
    if "y_offset" in metadata:
        parse_y_offset_text(metadata["y_offset"], n_y, error)
