"""How numbers are written for people (text, reports, the demo's table): one rule."""

from __future__ import annotations


def num(x: float | int | None, fmt: str = ".4g") -> str:
    """``x`` in ``fmt`` (integers as they are); ``n/a`` for a number that is not known."""
    if x is None:
        return "n/a"
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)
    return format(x, fmt)


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``1 log``, ``2 logs`` (``plural`` for nouns that do not take an ``s``)."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"
