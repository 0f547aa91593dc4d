"""The plots of the ``robustness`` study (matplotlib, Agg, no pyplot), from its JSON document.

Per model: the error against the model error eps (one log-log panel per estimator) and
against the samples N listened to; for the demo's front page, the bundled models side by
side. Values below :data:`FLOOR` are drawn at it (an exact zero has no logarithm), errors
with no finite stationary value at :data:`CEILING`, marked with a red cross.
"""

from __future__ import annotations

import io
from itertools import cycle
from typing import Any

from confaudit.maths.estimators.registry import KALMAN, REPLICA

#: The estimators the demo's overview draws: the optimal predictor (solid), the replica.
OVERVIEW = ((KALMAN, "o-"), (REPLICA, "s--"))
#: Values below this are drawn at it on the log axes.
FLOOR = 1e-32
#: Values with no finite stationary error (null) are drawn at this height, marked.
CEILING = 10.0


def _series(values: list[float | None]) -> tuple[list[float], list[bool]]:
    ys, none = [], []
    for v in values:
        none.append(v is None)
        ys.append(CEILING if v is None else max(v, FLOOR))
    return ys, none


def _bottom(estimators: dict[str, Any]) -> float:
    """The lower end of the y axis: a third of the smallest value drawn (at least FLOOR)."""
    vals = [
        max(v, FLOOR)
        for e in estimators.values()
        for key in ("median", "q90")
        for v in e.get(key, [])
        if v is not None
    ]
    return min(vals, default=1e-3) / 3.0


def _figure(ncols: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0 * ncols, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def plot_levels(doc: dict[str, Any], m: dict[str, Any]) -> bytes:
    """One log-log panel per estimator: median and q90 against eps, the 1e-3 line, eps*."""
    names = list(m["estimators"])  # the document's estimators, in report order
    fig = _figure(len(names))
    axes = fig.subplots(1, len(names), sharey=True, squeeze=False)[0]
    eps = doc["levels"]
    for ax, name in zip(axes, names, strict=True):
        e = m["estimators"][name]
        med, med_none = _series(e["median"])
        q90, q_none = _series(e["q90"])
        ax.loglog(eps, med, "o-", label="median")
        ax.loglog(eps, q90, "s--", alpha=0.7, label=f"{100 * doc['quantile']:g} % quantile")
        bad = [
            x
            for x, b in zip(
                eps, [m or q for m, q in zip(med_none, q_none, strict=True)], strict=True
            )
            if b
        ]
        if bad:
            ax.loglog(
                bad, [CEILING] * len(bad), "rx", ms=9, label="no stationary error (drawn at 10)"
            )
        ax.axhline(
            doc["leak_fraction"], color="grey", ls=":", label=f"{doc['leak_fraction']:g} of prior"
        )
        if e["tolerance"] is not None:
            ax.axvline(
                e["tolerance"],
                color="green",
                ls="-.",
                alpha=0.6,
                label=f"eps* = {e['tolerance']:g}",
            )
        ax.set_title(name)
        ax.set_xlabel("relative model error eps")
        ax.set_ylim(_bottom(m["estimators"]), CEILING * 3)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_ylabel("stationary error on xc / prior")
    what = {"all": "plant and controller", "controller": "controller", "plant": "plant"}
    fig.suptitle(
        f"{m['model'] or m['model_file']}: the attacker's {what[doc['perturb']]} matrices "
        "off by eps (relative, entrywise)"
    )
    return _png(fig)


def plot_identify(m: dict[str, Any]) -> bytes:
    """The free-response error against N (log-log), per estimator."""
    ident = m["identify"]
    fig = _figure(1.6)
    ax = fig.subplots()
    for k, (name, marker) in enumerate(zip(ident["estimators"], cycle("os^Dv"), strict=False)):
        e = ident["estimators"][name]
        ys, none = _series(e["median"])
        line = ax.loglog(ident["samples"], ys, marker + "-", label=f"{name} (median)")[0]
        bad = [n for n, b in zip(ident["samples"], none, strict=True) if b]
        if bad:
            ax.loglog(
                bad, [CEILING] * len(bad), "rx", ms=9, label="no finite error" if k == 0 else None
            )
        if e["exact_median"] is not None:
            ax.axhline(
                max(e["exact_median"], FLOOR),
                color=line.get_color(),
                ls="--",
                alpha=0.5,
                label=f"{name}, exact model",
            )
    ax.axhline(1.0, color="grey", ls=":", label="no knowledge (prior)")
    ax.set_xlabel("samples N of y and u overheard")
    ax.set_ylabel("free-response error / prior")
    ax.set_ylim(_bottom(ident["estimators"]), CEILING * 3)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(
        f"{m['model'] or m['model_file']}:\nthe controller identified from N samples", fontsize=10
    )
    return _png(fig)


def _name(m: dict[str, Any]) -> str:
    return str(m["model"] or m["model_file"])


def plot_overview(doc: dict[str, Any]) -> bytes:
    """The demo's figure: each model's median error against eps (kalman solid, replica
    dashed), and, with ``--identify``, against N, side by side."""
    has_n = any(m["identify"] is not None for m in doc["models"])
    fig = _figure(2 if has_n else 1.2)
    axes = fig.subplots(1, 2 if has_n else 1, squeeze=False)[0]
    ax = axes[0]
    lows = []
    for m, colour in zip(
        doc["models"], ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False
    ):
        for name, ls in OVERVIEW:
            ys, none = _series(m["estimators"][name]["median"])
            ax.loglog(doc["levels"], ys, ls, color=colour, label=f"{_name(m)}, {name}")
            bad = [x for x, b in zip(doc["levels"], none, strict=True) if b]
            if bad:
                ax.loglog(bad, [CEILING] * len(bad), "x", color=colour, ms=9)
        lows.append(_bottom(m["estimators"]))
    ax.axhline(
        doc["leak_fraction"], color="grey", ls=":", label=f"{doc['leak_fraction']:g} of prior"
    )
    ax.set_xlabel("relative model error eps")
    ax.set_ylabel("stationary error on xc / prior (median)")
    ax.set_ylim(min(lows), CEILING * 3)
    ax.set_title("error against the attacker's model error", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)
    if has_n:
        ax2 = axes[1]
        lows = []
        for m, colour in zip(
            doc["models"], ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=False
        ):
            ident = m["identify"]
            if ident is None:
                continue
            ys, _ = _series(ident["estimators"][KALMAN]["median"])
            ax2.loglog(ident["samples"], ys, "o-", color=colour, label=f"{_name(m)}, {KALMAN}")
            lows.append(_bottom(ident["estimators"]))
        ax2.axhline(1.0, color="grey", ls=":", label="no knowledge (prior)")
        ax2.set_xlabel("samples N of y and u overheard")
        ax2.set_ylabel("free-response error / prior (median)")
        ax2.set_ylim(min(lows), CEILING * 3)
        ax2.set_title("error against the samples overheard", fontsize=10)
        ax2.grid(True, which="both", alpha=0.3)
        ax2.legend(fontsize=6)
    return _png(fig)
