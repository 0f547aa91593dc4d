"""A "did you mean" for a mistyped topic or field name (the options get one in the CLI)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """`` (did you mean X?)`` for the option closest to ``word`` (:mod:`difflib`'s ratio at
    least 0.6, as for a mistyped option), else ``""``."""
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""
