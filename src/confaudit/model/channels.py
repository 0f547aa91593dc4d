"""Which rows of ``y`` and ``u`` a tap list names (``--sensors``, ``--actuators``).

A list is ``all``, ``none`` (or empty), or comma-separated items, each a channel name from
the model file's ``[plant] outputs`` / ``inputs`` (the first row of that name) or a 0-based
row index.
"""

from __future__ import annotations

from collections.abc import Sequence

from confaudit.errors import ModelError
from confaudit.model.records import Model


def resolve_channels(
    spec: str | Sequence[int] | None,
    count: int,
    names: Sequence[str] | None,
    *,
    parameter: str,
    default_all: bool,
) -> tuple[int, ...]:
    """The sorted row indices ``spec`` names among ``count`` rows.

    ``None`` is the default: every row when ``default_all``, else none.

    Raises
    ------
    ModelError
        An unknown name, an index out of range, a repeated row (``parameter`` names the
        option).
    """
    if spec is None:
        return tuple(range(count)) if default_all else ()
    if not isinstance(spec, str):
        items: list[str | int] = list(spec)
    else:
        text = spec.strip()
        if text.lower() == "all":
            return tuple(range(count))
        if text.lower() in ("none", ""):
            return ()
        items = [t.strip() for t in text.split(",")]
    out: list[int] = []
    known = list(names or ())
    for item in items:
        if isinstance(item, str) and item in known:
            idx = known.index(item)  # a name first (a name may look like a number)
        elif isinstance(item, int) or (isinstance(item, str) and item.isdigit()):
            idx = int(item)
            if not 0 <= idx < count:
                raise ModelError(
                    f"row {idx} out of range (the model has {count}: 0..{count - 1})",
                    parameter=parameter,
                )
        else:
            hint = f" (names: {', '.join(known)})" if known else " (the model names no channels)"
            raise ModelError(f"no channel {item!r}{hint}", parameter=parameter)
        if idx in out:
            raise ModelError(f"row {idx} given twice", parameter=parameter)
        out.append(idx)
    return tuple(sorted(out))


def channel_names(model: Model) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The model's names of the rows of ``y`` and ``u`` (empty when not named)."""
    p = model.plant
    if p is None:
        return (), ()
    return tuple(p.outputs or ()), tuple(p.inputs or ())
