"""The exposure matrix as a heat map (matplotlib, Agg backend, no pyplot).

Rows: the subsets of the sensor rows; columns: the subsets of the actuator rows (each
by size, then lexicographically: the empty set first). Colour: the limiting error as a
fraction of the prior, ``tr Sc_inf / tr Sc0``, on a log scale from ``1e-12`` (dark:
the attacker knows ``xc``) to 1 (light: it learns nothing). Leaking tap sets are marked
with a cross; minimal leaking ones with a circled cross.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np

from confaudit.maths.exposure import Exposure, subsets
from confaudit.outputs.exposure_text import attacker_label

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DPI = 110
#: Colour scale floor (the recursion's rounding is near 1e-15 of the prior).
FLOOR = 1e-12
#: Cells are labelled with their value up to this many rows and columns.
ANNOTATE = 8


def _labels(n: int, symbol: str, names: tuple[str, ...]) -> list[str]:
    def one(i: int) -> str:
        return names[i] if i < len(names) else f"{symbol}{i}"

    return ["—" if not s else ",".join(one(i) for i in s) for s in subsets(n)]


def exposure_grid(exp: Exposure) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """``(ratio, leaks, row labels, column labels)``: the matrix behind the heat map."""
    rows, cols = subsets(exp.n_sensors), subsets(exp.n_actuators)
    ratio = np.full((len(rows), len(cols)), np.nan)
    leaks = np.zeros((len(rows), len(cols)), dtype=bool)
    index = {(s, a): (i, j) for i, s in enumerate(rows) for j, a in enumerate(cols)}
    for r in exp.rows:
        i, j = index[r.key]
        if r.residual_ratio is not None:
            ratio[i, j] = r.residual_ratio
        leaks[i, j] = r.leaks
    return (
        ratio,
        leaks,
        _labels(exp.n_sensors, "y", exp.sensor_names),
        _labels(exp.n_actuators, "u", exp.actuator_names),
    )


def heatmap_png(exp: Exposure, title: str) -> bytes:
    """The heat map of one attacker's exposure as PNG bytes."""
    from matplotlib.colors import LogNorm

    ratio, leaks, ylab, xlab = exposure_grid(exp)
    n_r, n_c = ratio.shape
    fig = _figure((min(4.0 + 0.45 * n_c, 14.0), min(2.5 + 0.32 * n_r, 14.0)))
    ax = fig.add_subplot()
    shown = np.clip(ratio, FLOOR, 1.0)
    img = ax.imshow(
        np.ma.masked_invalid(shown),
        norm=LogNorm(vmin=FLOOR, vmax=1.0),
        cmap="viridis",
        aspect="auto",
        interpolation="nearest",
    )
    minimal = set(exp.minimal_leaking)
    rows, cols = subsets(exp.n_sensors), subsets(exp.n_actuators)
    small = n_r <= ANNOTATE and n_c <= ANNOTATE
    for i, s in enumerate(rows):
        for j, a in enumerate(cols):
            light = np.isfinite(shown[i, j]) and shown[i, j] > 1e-4
            colour = "black" if light else "white"
            if leaks[i, j]:
                mark = "⊗" if (s, a) in minimal else "×"
                ax.text(j, i, mark, ha="center", va="center", color=colour, fontsize=11)
            elif small and np.isfinite(ratio[i, j]):
                ax.text(
                    j, i, f"{ratio[i, j]:.2g}", ha="center", va="center", color=colour, fontsize=7
                )
    step_r = max(1, n_r // 32)
    step_c = max(1, n_c // 32)
    ax.set_yticks(range(0, n_r, step_r), ylab[::step_r], fontsize=7)
    ax.set_xticks(range(0, n_c, step_c), xlab[::step_c], fontsize=7, rotation=90)
    ax.set_ylabel("tapped sensors (rows of y)")
    ax.set_xlabel("tapped actuators (rows of u)")
    ax.set_title(f"{title}\n{attacker_label(exp)}: × leaks, ⊗ minimal leaking", fontsize=9)
    bar = fig.colorbar(img, ax=ax, shrink=0.85)
    bar.set_label("limiting error / prior (tr Σc∞ / tr Σc0)", fontsize=8)
    return _png(fig)


def exposure_panels_png(panels: list[tuple[str, Exposure]], ncols: int = 2) -> bytes:
    """Several small exposure matrices side by side (same colour scale), one per
    ``(title, exposure)``, row by row; leaking tap sets are marked with a cross."""
    from matplotlib.colors import LogNorm

    nrows = (len(panels) + ncols - 1) // ncols
    fig = _figure((3.2 * ncols + 1.2, 2.6 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    img = None
    for k, (title, exp) in enumerate(panels):
        ax = axes[k // ncols][k % ncols]
        ratio, leaks, ylab, xlab = exposure_grid(exp)
        img = ax.imshow(
            np.ma.masked_invalid(np.clip(ratio, FLOOR, 1.0)),
            norm=LogNorm(vmin=FLOOR, vmax=1.0),
            cmap="viridis",
            aspect="auto",
            interpolation="nearest",
        )
        for i, j in zip(*np.nonzero(leaks), strict=True):
            ax.text(j, i, "×", ha="center", va="center", color="white", fontsize=10)
        ax.set_yticks(range(len(ylab)), ylab, fontsize=6)
        ax.set_xticks(range(len(xlab)), xlab, fontsize=6, rotation=90)
        ax.set_title(title, fontsize=8)
    for k in range(len(panels), nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    if img is not None:
        bar = fig.colorbar(img, ax=axes, shrink=0.6)
        bar.set_label("limiting error / prior (× leaks)", fontsize=8)
    return _png(fig)


def _figure(size: tuple[float, float]) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()
