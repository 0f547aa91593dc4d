"""Which rows of ``y`` and ``u`` a tap list names (``--sensors``, ``--actuators``).

A list is ``all``, ``none``, or comma-separated items, each a channel name from the model
file's ``[plant] outputs`` / ``inputs`` (the first row of that name) or a 0-based row index.
An empty list, an empty item (``0,,1``, ``,``) or anything else is refused: an empty shell
variable must not turn a gate on every sensor into one on none (``none`` says none).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from confaudit.errors import ModelError
from confaudit.model.records import Model


def resolve_channels(
    spec: str | Sequence[int | str] | None,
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
        An empty list or item, an unknown name, an index out of range, a repeated row, a
        value that is no list (``parameter`` names the option).
    """
    if spec is None:
        return tuple(range(count)) if default_all else ()
    spec = tap_spec(spec, parameter)
    if isinstance(spec, str):
        text = spec.strip()
        if text.lower() == "all":
            return tuple(range(count))
        if text.lower() == "none":
            return ()
        items: list[str | int] = [t.strip() for t in text.split(",")]
    else:
        items = list(spec or ())
    out: list[int] = []
    known = list(names or ())
    for item in items:
        if isinstance(item, str) and item in known:
            idx = known.index(item)  # a name first (a name may look like a number)
        elif isinstance(item, int) or (isinstance(item, str) and item.isascii() and item.isdigit()):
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


def tap_spec(value: Any, parameter: str) -> str | tuple[int | str, ...] | None:
    """A tap list as :func:`resolve_channels` takes it: ``None``, a string, or a tuple of
    row indices and channel names (from any list or tuple of them). What can be judged
    without the model is judged here, so that a command refuses it before any work.

    Raises
    ------
    ModelError
        An empty string or an empty item in one (``","``, ``"0,,1"``); anything but a
        string or a sequence (a number, ``bytes``, a list holding other things).
    """
    if value is None:
        return value
    if isinstance(value, str):
        if not value.strip():
            raise ModelError(
                "an empty list of channels (say none for no channel, all for every one)",
                parameter=parameter,
            )
        if "" in (t.strip() for t in value.split(",")):
            raise ModelError(f"an empty item in {value!r}", parameter=parameter)
        return value
    if isinstance(value, list | tuple | range) and all(
        isinstance(i, str) or (isinstance(i, int) and not isinstance(i, bool)) for i in value
    ):
        return tuple(value)
    raise ModelError(
        "expected a comma-separated string or a sequence of row indices or channel names, "
        f"got {type(value).__name__}",
        parameter=parameter,
    )


def channel_names(model: Model) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The model's names of the rows of ``y`` and ``u`` (empty when not named)."""
    p = model.plant
    if p is None:
        return (), ()
    return tuple(p.outputs or ()), tuple(p.inputs or ())
