"""PNG figures of an audit for the Markdown/HTML report (matplotlib, Agg backend).

No pyplot: every figure is a :class:`matplotlib.figure.Figure` with its own
``FigureCanvasAgg``, rendered to bytes, so nothing global is touched and the caller
decides where the PNG goes (a file beside the ``.md``, or base64 inside the ``.html``).

Per estimator one figure (the paper's Figures 2 and 3, Section 5): on top
``||xc - xc^||`` on a log scale against the theoretical rms ``sqrt(tr Sc(k))``, the
leak threshold ``sqrt(eps tr Sigma0_c)`` and double-precision rounding, over a
logarithmic time axis so that the first samples and the last are both readable;
below, each component ``xc_j - xc^_j`` with its band ``+-sqrt(Sc(k)_jj)``, for the
first :data:`EARLY` samples and for the whole log. Long traces are drawn as a min/max
envelope per bin (:func:`confaudit.outputs._series.envelope`). A diverged estimator is drawn up
to its overflow, and the figure says so instead of drawing infinities.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.special

from confaudit._validate import FloatArray
from confaudit.maths.estimators.replay import EstimatorName, PredictorTrace
from confaudit.maths.findings import ALPHA
from confaudit.outputs._labels import component_labels
from confaudit.outputs._series import (
    ROUNDING,
    envelope,
    linear_edges,
    log_edges,
    row_norm,
    state_scale,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from confaudit.audit.core import AuditResult, EstimatorFinding

#: Samples shown in the "transient" panels.
EARLY = 100
#: Envelope bins per axis: more than the axis is wide in pixels at :data:`DPI`.
BINS = 1200
DPI = 110
#: Linear part of the symlog time axis (samples).
LINTHRESH = 10.0
#: Norms are drawn up to here: a diverged error passes 1e300 just before it overflows.
CEILING = 1e300

DESCRIPTION: dict[EstimatorName, str] = {
    "kalman": "optimal time-varying Kalman predictor (Section 3.1, eq. 5-6)",
    "observer": "fixed-gain observer Lz = [L̄; 0] (Theorem 2)",
    "replica": "controller replica x̂c(k+1) = Ac x̂c(k) + Bc y(k) (needs no plant model)",
}


def describe(result: AuditResult, name: EstimatorName) -> str:
    """What an estimator is; the ``kalman`` entry of a tapped attacker says which."""
    a = result.access
    if name == "kalman" and not a.is_paper(result.model.controller.n_y):
        return f"optimal {a.label()} (docs/attackers.md)"
    return DESCRIPTION[name]


def estimator_png(result: AuditResult, name: EstimatorName) -> bytes:
    """The figure of one estimator (see module docstring)."""
    f = result.estimators[name]
    fig = _figure((8.6, 5.0) if f.diverged else (8.6, 7.4))
    gs = fig.add_gridspec(2, 2, height_ratios=(1.0, 0.22) if f.diverged else (1.15, 1.0))
    top = fig.add_subplot(gs[0, :])
    fig.suptitle(f"{name}: {describe(result, name)}", fontsize=11)
    signal, what = _signal(f)
    _norm_panel(top, result, f, signal, what)
    if f.diverged:
        _message(fig.add_subplot(gs[1, :]), _diverged_text(result, f))
    else:
        early = fig.add_subplot(gs[1, 0])
        later = fig.add_subplot(gs[1, 1])
        _components(early, later, result, f, signal, what)
    return _png(fig)


def measurements_png(result: AuditResult) -> bytes:
    """The measurements ``y`` the listener hears: first samples and the whole log."""
    log = result.log
    fig = _figure((8.6, 3.8))
    early, full = fig.subplots(1, 2, sharey=True)
    fig.suptitle("measurements y (the sensor channel the listener hears)", fontsize=11)
    y = np.asarray(log.y, dtype=np.float64)
    names = component_labels(log, "measurement") or [f"y{j + 1}" for j in range(y.shape[1])]
    _lines(early, full, y, None, None, names, log.samples, later=False)
    _shade_missing(early, result, 0, min(log.samples, EARLY))
    _shade_missing(full, result, 0, log.samples)
    early.set_ylabel("y(k) as logged")
    return _png(fig)


def consistency_png(result: AuditResult) -> bytes | None:
    """Running mean of the kalman's NIS inside the chi-square funnel of the test."""
    k = result.estimators.get("kalman")
    if k is None or not isinstance(k.trace, PredictorTrace):
        return None
    nis = np.asarray(k.trace.nis, dtype=np.float64)
    ok = np.isfinite(nis)
    if not np.any(ok):
        return None
    n_y = result.model.controller.n_y
    count = np.cumsum(ok)
    mean = np.cumsum(np.where(ok, nis, 0.0)) / np.maximum(count, 1)
    idx = np.unique(np.geomspace(1, nis.size, 600).round().astype(np.int64)) - 1
    idx = idx[count[idx] > 0]
    n = count[idx].astype(np.float64)
    lo = 2.0 * scipy.special.gammaincinv(n * n_y / 2.0, ALPHA / 2.0) / n
    hi = 2.0 * scipy.special.gammaincinv(n * n_y / 2.0, 1.0 - ALPHA / 2.0) / n
    fig = _figure((8.6, 3.6))
    ax = fig.add_subplot()
    ax.fill_between(n, lo, hi, color="C2", alpha=0.2, lw=0, label=f"{1 - ALPHA:g} interval")
    ax.plot(n, mean[idx], color="C0", lw=1.2, label="running mean NIS of the kalman")
    ax.axhline(n_y, color="k", ls="--", lw=0.8, label=f"expected: n_y = {n_y}")
    spread = mean[idx]
    if np.nanmax(spread) > 10 * n_y or np.nanmin(spread) < n_y / 10:
        ax.set_yscale("log")
    ax.set_xscale("log")
    ax.set_xlim(1, max(float(n[-1]), 2.0))
    ax.set_xlabel("samples used")
    ax.set_ylabel("mean NIS")
    passed = result.consistency.passed
    verdict = "consistent" if passed else "INCONSISTENT: the model does not fit these data"
    ax.set_title(f"consistency test (normalised innovation squared): {verdict}", fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="best")
    return _png(fig)


# --- panels ---------------------------------------------------------------------------


def _signal(f: EstimatorFinding) -> tuple[FloatArray | None, str]:
    if f.error is not None:
        return np.asarray(f.error, dtype=np.float64), "xc − x̂c"
    if f.actuator_error is not None:
        return np.asarray(f.actuator_error, dtype=np.float64), "u − û (error seen through u)"
    return None, "x̂c"


def _norm_panel(
    ax: Axes,
    result: AuditResult,
    f: EstimatorFinding,
    signal: FloatArray | None,
    what: str,
) -> None:
    log, th = result.log, result.theory
    stop = f.trace.diverged_at if f.trace.diverged_at is not None else log.samples
    scale = state_scale(log.xc, th.prior_trace)
    rounding = ROUNDING * scale
    floor = 1e-3 * rounding
    edges = log_edges(stop, BINS)
    seen: list[FloatArray] = []  # what is drawn, for the y limits
    if signal is not None and stop > 0:
        norm = np.minimum(row_norm(signal[:stop]), CEILING)
        zeros = norm == 0.0
        norm = np.where(zeros, floor, norm)
        _trace(ax, norm, edges, color="C0", label=f"‖{what}‖")
        seen.append(norm)
        if np.any(zeros):
            ax.axhline(floor, color="C0", ls=":", lw=0.8, label="exactly 0 (drawn at this level)")
    if isinstance(f.trace, PredictorTrace) and f.band is not None and stop > 0:
        theory = np.sqrt(np.sum(np.asarray(f.trace.sigma_c_diag)[:stop], axis=1))
        resolved = _resolved(f.trace)
        # an overflowed covariance (a diverging observer) is not drawn at all
        theory = np.where(np.isfinite(theory), np.where(theory == 0.0, floor, theory), np.nan)
        theory = np.minimum(theory, CEILING)
        above = np.where(theory > resolved, theory, np.nan)
        _trace(
            ax,
            above,
            edges,
            color="k",
            label="√tr Σc(k): rms of ‖xc − x̂c‖ under the model",
            smooth=True,
            ls="--",
        )
        if np.any(theory <= resolved):
            below = np.where(theory <= resolved, theory, np.nan)
            _trace(
                ax,
                below,
                edges,
                color="grey",
                label="… at the covariance's rounding level (not resolved)",
                smooth=True,
                ls=":",
            )
        seen.append(theory)
    # the audit's observed leak time uses tr Sigma0_c, or without a plant the log's own
    # mean ||xc||^2 (audit._empirical_prior): draw the threshold it was measured against
    prior, what_prior = th.prior_trace, "tr Σ0,c"
    if prior is None and log.xc is not None:
        prior, what_prior = state_scale(log.xc, None) ** 2, "mean ‖xc‖² of the log"
    if prior is not None and prior > 0 and f.error is not None:
        eps = th.options.epsilon
        level = np.sqrt(eps * prior)
        ax.axhline(
            level,
            color="C3",
            ls=":",
            lw=1.0,
            label=f"leak threshold √(ε · {what_prior}), ε = {eps:g}",
        )
        seen.append(np.array([level]))
    if f.error is not None and seen and np.nanmin(np.concatenate(seen)) <= 1e3 * rounding:
        ax.axhline(rounding, color="grey", ls="-.", lw=0.8, label="double-precision rounding of xc")
        seen.append(np.array([rounding]))
    if f.observed_leak_time is not None:
        k = f.observed_leak_time
        ax.axvline(k, color="C3", lw=0.8, alpha=0.6, label=f"below the threshold from k = {k}")
    if f.trace.diverged_at is not None:
        ax.axvline(
            f.trace.diverged_at, color="C3", lw=1.2, label=f"overflow at k = {f.trace.diverged_at}"
        )
    _set_log_limits(ax, seen)
    _time_axis(ax, log.samples, log.sample_time)
    ax.set_ylabel("norm (log scale)")
    ax.set_title(_norm_title(f, what), fontsize=9.5)
    ax.grid(True, which="major", alpha=0.25)
    ax.legend(fontsize=7.5, loc="best")


def _resolved(trace: PredictorTrace) -> float:
    """The smallest standard deviation the covariance recursion resolves.

    ``Sz`` is accurate to about eps times its largest entry, so ``sqrt(Sc_jj)`` below
    ``sqrt(eps max Sz_ii)`` is rounding: there the recursion stalls (the gain froze)
    while the error itself falls on to eps times ``|xc|``.
    """
    cov = np.asarray(trace.final_covariance)
    if not np.all(np.isfinite(cov)):
        return 0.0
    return float(np.sqrt(ROUNDING * float(np.max(np.abs(np.diag(cov))))))


def _set_log_limits(ax: Axes, seen: list[FloatArray]) -> None:
    """A log y axis with limits (and, near overflow, ticks) from the data drawn:
    matplotlib's autoscaling and log tick locator overflow on a range reaching 1e300."""
    from matplotlib.ticker import FixedLocator, NullLocator

    v = np.concatenate([np.ravel(a) for a in seen]) if seen else np.ones(1)
    v = v[np.isfinite(v) & (v > 0)]
    if not v.size:
        v = np.ones(1)
    lo, hi = float(v.min()) / 4.0, float(v.max()) * 4.0
    huge = hi > 1e200
    ax.set_ylim(lo, 1e305 if huge else hi)  # before the scale: no autoscaling
    ax.set_yscale("log")
    if huge:
        first, last = int(np.floor(np.log10(lo))), 300
        step = max(1, int(np.ceil((last - first) / 8 / 10)) * 10)
        ax.yaxis.set_major_locator(FixedLocator([10.0**d for d in range(first, last + 1, step)]))
        ax.yaxis.set_minor_locator(NullLocator())


def _norm_title(f: EstimatorFinding, what: str) -> str:
    s = f.summary if f.error is not None else f.actuator_summary
    if f.diverged:
        return f"‖{what}‖ grows without bound and overflows at k = {f.trace.diverged_at}"
    if s is not None and s.final_error_rms is not None:
        rel = "" if s.relative_final_error is None else f", relative {s.relative_final_error:.3g}"
        return f"final rms {s.final_error_rms:.3g}{rel} over the last {s.tail_samples} samples"
    if f.band is not None:
        return "the log has no controller state: the listener's uncertainty under the model"
    return "the log has no controller state to compare with"


def _components(
    early: Axes,
    later: Axes,
    result: AuditResult,
    f: EstimatorFinding,
    signal: FloatArray | None,
    what: str,
) -> None:
    n = result.log.samples
    band = None if f.band is None else np.asarray(f.band, dtype=np.float64)
    resolved = _resolved(f.trace) if isinstance(f.trace, PredictorTrace) else 0.0
    if signal is None:
        signal = np.asarray(f.trace.xc_hat, dtype=np.float64)
        names = [f"x̂c{j + 1}" for j in range(signal.shape[1])]
        centre: FloatArray | None = signal
        early.set_ylabel("estimate x̂c (band around it)")
    else:
        actuator = what.startswith("u")
        names = error_labels("u" if actuator else "xc", signal.shape[1])
        centre = None
        early.set_ylabel(what.split(" (")[0] + " per component")
        if actuator:
            band = None  # the band is of xc, not of u
    _lines(early, later, signal, band, centre, names, n, later=True, resolved=resolved)


def error_labels(signal: str, m: int) -> list[str]:
    """Legend of each error component: ``xc1 − x̂c1`` (state) or ``u1 − û1`` (actuator)."""
    hat = "x̂c" if signal == "xc" else "û"
    return [f"{signal}{j + 1} − {hat}{j + 1}" for j in range(m)]


def _lines(
    early: Axes,
    rest: Axes,
    values: FloatArray,
    band: FloatArray | None,
    centre: FloatArray | None,
    names: list[str],
    n: int,
    *,
    later: bool,
    resolved: float = 0.0,
) -> None:
    """Components over the first :data:`EARLY` samples (``early``) and, in ``rest``, over
    the samples after them (``later``) or over the whole log (each panel its own scale).
    The band is left out of ``rest`` where it is below ``resolved`` (rounding)."""
    from matplotlib.ticker import MaxNLocator

    head = min(n, EARLY)
    k = np.arange(head)
    start = head if later else 0
    edges = linear_edges(start, n, BINS)
    for j, name in enumerate(names):
        c = f"C{j % 10}"
        early.plot(k, values[:head, j], ".-", color=c, lw=0.8, ms=2.5, label=name)
        if n > start:
            _trace(rest, values[:, j], edges, color=c, label=name)
        if band is not None:
            mid = np.zeros(n) if centre is None else centre[:, j]
            lo, hi = mid - band[:, j], mid + band[:, j]
            early.fill_between(k, lo[:head], hi[:head], color=c, alpha=0.13, lw=0)
            if n > start:
                shown = band[:, j] > resolved
                label = "±√Σc(k)jj" if j == 0 and np.any(shown[start:]) else None
                _trace(
                    rest,
                    np.where(shown, hi, np.nan),
                    edges,
                    color=c,
                    smooth=True,
                    ls="--",
                    lw=0.7,
                    label=label,
                )
                _trace(
                    rest, np.where(shown, lo, np.nan), edges, color=c, smooth=True, ls="--", lw=0.7
                )
    if band is not None:
        early.plot([], [], color="grey", alpha=0.4, lw=6, label="±√Σc(k)jj")
    early.set_title(f"first {head} samples", fontsize=9.5)
    if n <= start:
        _message(rest, f"the log has only {n} samples")
    else:
        span = f"samples {start} … {n - 1}" if later else f"all {n} samples"
        binned = " (min/max per bin)" if edges.size - 1 < n - start else ""
        rest.set_title(span + binned, fontsize=9.5)
        rest.set_xlabel("sample k")
        rest.xaxis.set_major_locator(MaxNLocator(5, integer=True))
        rest.grid(True, alpha=0.25)
        if band is not None and np.any(band[start:] > resolved):
            rest.legend(fontsize=7.5, loc="best")
    early.set_xlabel("sample k")
    early.grid(True, alpha=0.25)
    early.legend(fontsize=7.5, loc="best")


def _trace(
    ax: Axes,
    y: FloatArray,
    edges: Any,
    *,
    color: str,
    label: str | None = None,
    smooth: bool = False,
    ls: str = "-",
    lw: float = 0.9,
) -> None:
    """Draw ``y`` over the bins ``edges``: raw when one sample per bin, else its envelope."""
    if edges.size - 1 >= edges[-1] - edges[0]:
        x = np.arange(edges[0], edges[-1])
        ax.plot(x, y[edges[0] : edges[-1]], color=color, ls=ls, lw=lw, label=label)
        return
    centre, lo, hi = envelope(y, edges)
    if smooth:
        ax.plot(centre, hi, color=color, ls=ls, lw=lw, label=label)
    else:
        ax.fill_between(centre, lo, hi, color=color, alpha=0.55, lw=0.5, ec=color, label=label)


def _time_axis(ax: Axes, n: int, ts: float) -> None:
    """Symlog sample axis below, seconds above (a twin axis: secondary axes cannot follow
    a symlog scale)."""
    ax.set_xscale("symlog", linthresh=LINTHRESH, linscale=0.6)
    ax.set_xlim(0, max(n - 1, 1))
    ax.set_xlabel("sample k")
    top = ax.twiny()
    top.set_xscale("symlog", linthresh=LINTHRESH * ts, linscale=0.6)
    top.set_xlim(0, max(n - 1, 1) * ts)
    top.set_xlabel("time since the log's start (s)", fontsize=8)
    top.tick_params(labelsize=7.5)


def _shade_missing(ax: Axes, result: AuditResult, start: int, stop: int) -> None:
    """Grey spans over the missing samples in ``[start, stop)`` (the first 200 ranges)."""
    shown = [
        (max(a, start), min(b, stop))
        for a, b in result.log.damage.missing_ranges
        if a < stop and b > start
    ]
    for i, (a, b) in enumerate(shown[:200]):
        ax.axvspan(
            a - 0.5, b - 0.5, color="grey", alpha=0.25, lw=0, label="missing" if i == 0 else None
        )


def _diverged_text(result: AuditResult, f: EstimatorFinding) -> str:
    th, ts = result.theory, result.log.sample_time
    k = f.trace.diverged_at
    assert k is not None
    return (
        f"The {f.name}'s estimate diverged: its error grows like ρ(Ac)^k with "
        f"ρ(Ac) = {th.controller_spectral_radius:.4g} > 1 and overflowed double precision "
        f"at k = {k} (t = {k * ts:g} s). A fixed-gain estimator cannot follow an unstable "
        "controller (Theorem 2); nothing is plotted beyond the overflow."
    )


def _message(ax: Axes, text: str) -> None:
    ax.axis("off")
    ax.text(0.02, 0.9, text, va="top", ha="left", wrap=True, fontsize=10, transform=ax.transAxes)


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
