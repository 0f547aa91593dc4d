"""The figure-equivalents of the paper's Figures 2, 3 and 4 (matplotlib, Agg, no pyplot).

Each function draws one :class:`matplotlib.figure.Figure` on its own Agg canvas (nothing
global is touched) and writes the PNG through :mod:`confaudit._atomic`. Inputs are the
arrays of the audits: the attacker's error ``e_c(k) = xc(k) - xc^(k)`` of the Kalman
predictor (``xc^`` from ``y(0..k-1)``), its theoretical standard deviation
``sqrt(diag Sc(k))`` and, for Figure 4, the logged ``x1`` and ``xc1``.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from confaudit import _atomic
from confaudit._validate import FloatArray

DPI = 110
COLOURS = ("tab:blue", "tab:orange", "tab:green")


@dataclass(frozen=True, eq=False)
class ErrorTrace:
    """The attacker's error on ``xc`` (``samples x n_c``), its band (same shape), and the
    step from which the predictor froze its covariance as converged."""

    error: FloatArray
    band: FloatArray | None
    converged_at: int | None = None


@dataclass(frozen=True, eq=False)
class DefendedTrace:
    """Figure 4's three signals for one budget ``gamma_p``."""

    gamma_p: float
    error_1: FloatArray
    x_1: FloatArray
    xc_1: FloatArray
    plant_degradation: float | None = None


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, target: str | os.PathLike[str]) -> Path:
    with _atomic.atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return Path(target)


def figure2(
    ks: ErrorTrace, ku: ErrorTrace, target: str | os.PathLike[str], *, sample_time: float
) -> Path:
    """Figure 2: K_S's error decays to rounding within a few dozen steps; K_U's stays noisy."""
    fig = _figure((8.0, 8.0))
    axes = fig.subplots(3, 1, sharex=True)
    k = np.arange(ks.error.shape[0])
    for ax, trace, title in (
        (axes[0], ks, "stable controller K_S: ρ(A − BK_S − LC) = 0.4167"),
        (axes[1], ku, "unstable controller K_U: eigenvalue 1.5"),
    ):
        for j in range(trace.error.shape[1]):
            ax.plot(
                k, trace.error[: k.size, j], color=COLOURS[j], lw=1.0, label=f"$e_{{z,{j + 4}}}(k)$"
            )
        ax.axhline(0.0, color="grey", lw=0.6)
        ax.set_ylabel("xc − x̂c")
        ax.set_title(title, fontsize=10)
        ax.legend(loc="upper right", ncols=3, fontsize=8)
        ax.grid(True, alpha=0.3)
    ax = axes[2]
    for trace, name, colour in ((ks, "K_S", "tab:blue"), (ku, "K_U", "tab:red")):
        norm = np.sqrt(np.sum(trace.error[: k.size] ** 2, axis=1))
        ax.semilogy(k, np.maximum(norm, 1e-18), color=colour, lw=1.0, label=f"{name}: ‖e_c(k)‖")
        if trace.band is not None:
            theory = np.sqrt(np.sum(trace.band[: k.size] ** 2, axis=1))
            end = k.size
            if trace.converged_at is not None and theory[-1] < 1e-6 * theory[0]:
                # frozen at the rounding level of the whole covariance: not a limit of Sc
                end = min(end, trace.converged_at + 1)
            ax.semilogy(
                k[:end], np.maximum(theory[:end], 1e-18), color=colour, ls="--", lw=1.0,
                label=f"{name}: √tr Σc(k) (theory)",
            )  # fmt: skip
            if end < k.size:
                ax.annotate(
                    f"Σz(k) converged to rounding at k = {end - 1}",
                    (k[end - 1], theory[end - 1]), xytext=(12, 6), textcoords="offset points",
                    fontsize=8, color=colour,
                )  # fmt: skip
    ax.set_ylim(1e-17, 30)
    ax.set_xlabel(f"k (samples of {sample_time:g} s)")
    ax.set_ylabel("‖xc − x̂c‖")
    ax.legend(loc="center right", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Figure 2: attacker's error on the controller state, K_S vs K_U")
    return _save(fig, target)


def log_bins(n: int, bins: int = 60) -> list[tuple[int, int]]:
    """Consecutive ``[lo, hi)`` index ranges covering ``1 .. n-1``, equal on a log scale."""
    edges = np.unique(np.round(np.geomspace(1, n, bins + 1)).astype(int))
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def figure3(
    ki: ErrorTrace,
    target: str | os.PathLike[str],
    *,
    ks_band: FloatArray | None = None,
    bins: int = 60,
) -> Path:
    """Figure 3: K_I's error over the whole log on log-log axes: it falls like ``k^-1/2``
    (Proposition 3: not exponentially), with K_S's exponential fall for contrast."""
    n = ki.error.shape[0]
    fig = _figure((8.0, 5.6))
    ax = fig.subplots()
    ranges = log_bins(n, bins)
    centre = np.array([np.sqrt(a * max(b - 1, a)) for a, b in ranges])
    stride = max(1, n // 20000)
    sample = np.unique(np.concatenate([np.arange(1, min(n, 200)), np.arange(200, n, stride)]))
    sample = sample[sample < n]
    for j in range(ki.error.shape[1]):
        c = COLOURS[j]
        ax.loglog(sample, np.abs(ki.error[sample, j]), ".", ms=1.0, color=c, alpha=0.2, mew=0)
        rms = [np.sqrt(np.mean(ki.error[a:b, j] ** 2)) for a, b in ranges]
        ax.loglog(centre, rms, "o-", color=c, ms=3, lw=1.2, label=f"$e_{{z,{j + 4}}}$: rms per bin")
        if ki.band is not None:
            ax.loglog(
                np.arange(1, n), ki.band[1:, j], "--", color=c, lw=1.0,
                label=f"√Σc,{j + 1}{j + 1}(k) (theory)",
            )  # fmt: skip
    ref = ki.band[1:, 2] if ki.band is not None else None
    if ref is not None:
        k0 = 100
        kk = np.array([k0, n - 1], dtype=float)
        ax.loglog(
            kk, 3.0 * ref[k0 - 1] * np.sqrt(k0 / kk), ":", color="black", lw=1.5,
            label="slope k^(−1/2) (shifted up)",
        )  # fmt: skip
    if ks_band is not None:
        theory = np.sqrt(np.sum(ks_band**2, axis=1))
        m = min(theory.size, 60)
        ax.loglog(
            np.arange(1, m), np.maximum(theory[1:m], 1e-18), "-", color="grey", lw=2.0,
            label="K_S: √tr Σc(k) (exponential)",
        )  # fmt: skip
    ax.set_ylim(1e-8, 10)
    ax.set_xlim(1, n)
    ax.set_xlabel("k (samples)")
    ax.set_ylabel("|xc,j − x̂c,j|")
    ax.set_title(
        f"Figure 3: marginal controller K_I (eigenvalue 1), time-varying Kalman predictor, "
        f"{n:,} steps",
        fontsize=10,
    )
    ax.legend(loc="lower left", fontsize=8, ncols=2)
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, target)


def figure4(
    traces: Sequence[DefendedTrace], target: str | os.PathLike[str], *, sample_time: float
) -> Path:
    """Figure 4: K_S defended at each budget: the attacker's first error component (upper),
    the plant's ``x1`` (centre), the controller's ``xc1`` (lower)."""
    fig = _figure((8.0, 8.0))
    axes = fig.subplots(3, 1, sharex=True)
    styles = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    ordered = sorted(traces, key=lambda t: -t.gamma_p)  # the larger budget behind
    for i, t in enumerate(ordered):
        k = np.arange(t.error_1.size)
        colour = styles[i % len(styles)]
        label = f"γp = {t.gamma_p:g}"
        alpha = 0.85 if i == 0 else 1.0
        axes[0].plot(k, t.error_1, color=colour, lw=0.9, alpha=alpha, label=label)
        axes[1].plot(k, t.x_1, color=colour, lw=0.9, alpha=alpha, label=label)
        axes[2].plot(k, t.xc_1, color=colour, lw=0.9, alpha=alpha, label=label)
    for ax, ylabel, title in (
        (axes[0], "$e_{z,4}(k)$", "attacker's error on xc,1 (time-varying Kalman predictor)"),
        (axes[1], "$x_1(k)$", "plant state x1"),
        (axes[2], "$x_{c,1}(k)$", "controller state xc1"),
    ):
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.axhline(0.0, color="grey", lw=0.6)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncols=2)
    known = [t for t in ordered if t.plant_degradation is not None]
    if known:
        text = ", ".join(f"{t.plant_degradation:.2g}" for t in known)
        axes[1].set_title(
            f"plant state x1: the trajectories nearly coincide (plant block of tr ΔΣ0: {text})",
            fontsize=10,
        )
    axes[2].set_xlabel(f"k (samples of {sample_time:g} s)")
    fig.suptitle("Figure 4: noise injection (Σν by the SDP of Proposition 5) on K_S")
    return _save(fig, target)
