"""How result records show themselves in a notebook: a ``repr`` of a few lines and an HTML
block (a sentence, a small table, a plot as inline SVG).

At the lowest layer whose records need it (:class:`~confaudit.model.records.Model`), so
that the theory's and the audit's results use the same rendering. No numbers are
computed here: the records pass what they show. A ``repr`` is kept to
:data:`MAX_REPR` characters whatever the model's size (a notebook prints it whole).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

#: The longest ``repr`` a record gives (lines past it are cut, the cut said).
MAX_REPR = 2000
#: The plot's size in CSS pixels.
SVG_WIDTH, SVG_HEIGHT = 420, 140
#: Points of a plotted line (a line with more is thinned to this many, evenly).
SVG_POINTS = 400
#: matplotlib's tab10, the reports' colours.
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")

Rows = Sequence[tuple[str, str]]


def num(x: float | int | None, fmt: str = ".4g") -> str:
    """``x`` for people: integers as they are, floats in ``fmt``, ``n/a`` when unknown."""
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, int | np.integer):
        return str(int(x))
    return format(float(x), fmt)


def text_repr(name: str, headline: str, rows: Rows) -> str:
    """``<name: headline`` then one ``key: value`` line per row, ``>``; at most
    :data:`MAX_REPR` characters (rows past that are dropped, their number said)."""
    head = f"<{name}: {headline}"
    lines = [head, *(f"  {k}: {v}" for k, v in rows)]
    out, used = [], 1
    for i, line in enumerate(lines):
        rest = len(lines) - i
        tail = f"  ... {rest} more" if rest else ""
        if used + len(line) + 1 + len(tail) + 1 > MAX_REPR and i:
            out.append(tail)
            break
        out.append(line[: MAX_REPR - 2])
        used += len(line) + 1
    return "\n".join(out) + ">"


def html_block(name: str, sentence: str, rows: Rows, plot: str = "") -> str:
    """A record as HTML: its name and ``sentence`` in bold, ``rows`` as a two-column table,
    then ``plot`` (an :func:`svg_lines` figure, or nothing)."""
    cells = "".join(
        f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
        f"<td style='text-align:left'>{html.escape(v)}</td></tr>"
        for k, v in rows
    )
    return (
        f"<div class='confaudit'><p><b>{html.escape(name)}</b>: {html.escape(sentence)}</p>"
        f"<table>{cells}</table>{plot}</div>"
    )


def svg_lines(
    title: str,
    lines: Sequence[tuple[str, npt.ArrayLike, npt.ArrayLike]],
    *,
    x_label: str = "k",
) -> str:
    """``lines`` (``(label, x, y)``) as an inline SVG plot with its ``title``, the y range
    and the x range written at the axes; non-finite points are left out. Empty when no
    line has two finite points."""
    data = []
    for label, x, y in lines:
        xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        ok = np.isfinite(xa) & np.isfinite(ya)
        xa, ya = xa[ok], ya[ok]
        if xa.size > SVG_POINTS:
            pick = np.linspace(0, xa.size - 1, SVG_POINTS).round().astype(np.int64)
            xa, ya = xa[pick], ya[pick]
        if xa.size >= 2:
            data.append((label, xa, ya))
    if not data:
        return ""
    x0 = min(float(d[1][0]) for d in data)
    x1 = max(float(d[1][-1]) for d in data)
    y0 = min(float(d[2].min()) for d in data)
    y1 = max(float(d[2].max()) for d in data)
    if not x1 > x0:
        x1 = x0 + 1.0
    if not y1 > y0:
        y0, y1 = y0 - 0.5, y1 + 0.5
    left, right, top, bottom = 52.0, 8.0, 18.0, 20.0
    w, h = SVG_WIDTH - left - right, SVG_HEIGHT - top - bottom
    parts = [
        f"<svg xmlns='http://www.w3.org/2000/svg' width='{SVG_WIDTH}' height='{SVG_HEIGHT}' "
        f"viewBox='0 0 {SVG_WIDTH} {SVG_HEIGHT}' font-family='sans-serif' font-size='10'>",
        f"<title>{html.escape(title)}</title>",
        f"<text x='{left}' y='12'>{html.escape(title)}</text>",
        f"<rect x='{left}' y='{top}' width='{w}' height='{h}' fill='none' stroke='#999'/>",
        f"<text x='{left - 4}' y='{top + 8}' text-anchor='end'>{num(y1, '.3g')}</text>",
        f"<text x='{left - 4}' y='{top + h}' text-anchor='end'>{num(y0, '.3g')}</text>",
        f"<text x='{left}' y='{SVG_HEIGHT - 6}'>{num(x0, '.6g')}</text>",
        f"<text x='{left + w}' y='{SVG_HEIGHT - 6}' text-anchor='end'>"
        f"{html.escape(x_label)} = {num(x1, '.6g')}</text>",
    ]
    for i, (label, xa, ya) in enumerate(data):
        px = left + (xa - x0) / (x1 - x0) * w
        py = top + (y1 - ya) / (y1 - y0) * h
        points = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(px.tolist(), py.tolist(), strict=True))
        colour = _COLOURS[i % len(_COLOURS)]
        parts.append(
            f"<polyline fill='none' stroke='{colour}' stroke-width='1.2' points='{points}'>"
            f"<title>{html.escape(label)}</title></polyline>"
        )
        parts.append(
            f"<text x='{left + w - 4}' y='{top + 12 + 11 * i}' text-anchor='end' "
            f"fill='{colour}'>{html.escape(label)}</text>"
        )
    parts.append("</svg>")
    return "".join(parts)


def log10_or_nan(x: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """``log10`` of non-negative numbers for a plot (zeros and non-finite values: NaN,
    left out of the line)."""
    a = np.asarray(x, dtype=np.float64)
    out = np.full(a.shape, math.nan)
    ok = np.isfinite(a) & (a > 0.0)
    out[ok] = np.log10(a[ok])
    return out


def compact_repr(obj: object) -> str:
    """A dataclass's fields in one line each, arrays by dtype and shape only (a record of
    per-sample arrays would otherwise print them)."""
    import dataclasses

    rows = []
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        if not f.repr:
            continue
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            text = f"{v.dtype}[{'x'.join(map(str, v.shape))}]"
        elif isinstance(v, dict):
            text = "{" + ", ".join(map(str, v)) + "}"
            text = text if len(text) <= 120 else text[:116] + "...}"
        elif isinstance(v, list | tuple) and len(v) > 8:
            text = f"{type(v).__name__} of {len(v)}"
        elif dataclasses.is_dataclass(v):
            text = type(v).__name__
        else:
            text = repr(v)
            if len(text) > 120:
                text = text[:117] + "..."
        rows.append((f.name, text))
    return text_repr(type(obj).__name__, f"{len(rows)} fields", rows)
