"""The trade-off curve of ``confaudit defend --sweep ... --plot OUT.png`` (matplotlib, Agg).

No pyplot: a :class:`matplotlib.figure.Figure` with an Agg canvas, so nothing global is
touched; the PNG is written through :mod:`confaudit._atomic`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from confaudit import _atomic
from confaudit.errors import OutputError
from confaudit.maths.defence.against import AgainstResult
from confaudit.maths.defence.design import DefenceResult


def plot_sweep(
    results: Sequence[DefenceResult], target: str | os.PathLike[str], *, force: bool = True
) -> None:
    """Draw the attacker's residual on ``xc`` and the degradation split against ``gamma_p``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not results:
        raise OutputError(f"{target}: nothing to plot (empty sweep)")
    g = [r.options.gamma_p for r in results]
    fig = Figure(figsize=(6.4, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    ax.loglog(g, [r.attacker_error("after", True) for r in results], "o-", label="attacker tr Σc∞")
    ctrl = [max(r.controller_degradation, 1e-300) for r in results]
    plant = [max(r.plant_degradation, 1e-300) for r in results]
    ax.loglog(g, ctrl, "s--", label="tr ΔΣ0, controller block")
    ax.loglog(g, plant, "^:", label="tr ΔΣ0, plant block")
    ax.set_ylabel("trace")
    ax.set_title(f"noise-injection defence ({results[0].options.objective} objective)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ratio = [r.verdict_after.residual_ratio for r in results]
    ax2.semilogx(g, [float("nan") if v is None else v for v in ratio], "o-")
    floor = results[0].options.theory.min_residual
    ax2.axhline(floor, color="grey", ls="--", label=f"'partial' below {floor:g}")
    ax2.set_ylim(0.0, 1.05)
    ax2.set_xlabel("budget γp")
    ax2.set_ylabel("residual ratio tr Σc∞ / tr Σ̃0,c")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend()
    with _atomic.atomic_path(target, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=120)


def plot_against(
    results: Sequence[AgainstResult], target: str | os.PathLike[str], *, force: bool = True
) -> None:
    """The chosen attacker's error against ``gamma_p``: the design against it beside the
    paper's design (Proposition 5) at the same budget."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not results:
        raise OutputError(f"{target}: nothing to plot (empty sweep)")
    g = [r.options.gamma_p for r in results]
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    label = results[0].access.label()
    ax.loglog(g, [max(r.error_after, 1e-300) for r in results], "o-", label="designed against it")
    if all(r.paper_error is not None for r in results):
        paper = [max(float(r.paper_error or 0.0), 1e-300) for r in results]
        ax.loglog(g, paper, "s--", label="the paper's design")
    ax.set_xlabel("budget γp")
    ax.set_ylabel("attacker's stationary error")
    ax.set_title(label)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    with _atomic.atomic_path(target, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
