"""PNG figures of an audit for the Markdown/HTML report (matplotlib, Agg backend).

No pyplot: every figure is a :class:`matplotlib.figure.Figure` with its own
``FigureCanvasAgg``, rendered to bytes, so nothing global is touched and the caller
decides where the PNG goes (a file beside the ``.md``, or base64 inside the ``.html``).

Per estimator one figure (the paper's Figures 2 and 3, Section 5): on top
``||xc - xc^||`` on a log scale against the theoretical rms ``sqrt(tr Sc(k))``, the
leak threshold ``sqrt(eps tr Sigma0_c)`` and double-precision rounding, over a
logarithmic time axis so that the first samples and the last are both readable;
below, each component ``xc_j - xc^_j`` with its band ``+-sqrt(Sc(k)_jj)``, for the
first :data:`EARLY` samples and for the whole log. Everything is drawn from the audit's
decimated traces (:class:`confaudit.audit.analyse.AuditSeries`): the first samples exactly,
long traces as the min/max envelope of their buckets merged into at most :data:`BINS`
bins per axis, so a figure costs the same for any length of log. A diverged estimator is
drawn up to its overflow, and the figure says so instead of drawing infinities.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np
import scipy.special

from confaudit._validate import FloatArray
from confaudit.maths.decimate import HEAD, Decimated
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import KALMAN, EstimatorName
from confaudit.maths.findings import ALPHA
from confaudit.outputs._labels import component_labels
from confaudit.outputs._series import ROUNDING, state_scale

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from confaudit.audit.core import AuditResult, EstimatorFinding

#: Samples shown in the "transient" panels (the traces keep that many exactly).
EARLY = HEAD
#: Envelope bins per axis: more than the axis is wide in pixels at :data:`DPI`.
BINS = 1200
DPI = 110
#: Linear part of the symlog time axis (samples).
LINTHRESH = 10.0
#: Norms are drawn up to here: a diverged error passes 1e300 just before it overflows.
CEILING = 1e300


def describe(result: AuditResult, name: EstimatorName) -> str:
    """What an estimator is (its registry entry's description); the ``kalman`` entry of a
    tapped attacker says which.

    Raises
    ------
    ModelError
        No estimator is registered under ``name``.
    """
    a = result.access
    if name == KALMAN and not a.is_paper(result.model.controller.n_y):
        return f"optimal {a.label()} (docs/attackers.md)"
    return registry.get(name).description


def estimator_png(result: AuditResult, name: EstimatorName) -> bytes:
    """The figure of one estimator (see module docstring)."""
    f = result.estimators[name]
    fig = _figure((8.6, 5.0) if f.diverged else (8.6, 7.4))
    gs = fig.add_gridspec(2, 2, height_ratios=(1.0, 0.22) if f.diverged else (1.15, 1.0))
    top = fig.add_subplot(gs[0, :])
    fig.suptitle(f"{name}: {describe(result, name)}", fontsize=11)
    signal, what = _signal(result, f)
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
    y = result.series.log["y"]
    names = component_labels(log, "measurement") or [f"y{j + 1}" for j in range(y.m)]
    _lines(early, full, y, None, None, names, log.samples, later=False)
    _shade_missing(early, result, 0, min(log.samples, EARLY))
    _shade_missing(full, result, 0, log.samples)
    early.set_ylabel("y(k) as logged")
    return _png(fig)


def consistency_png(result: AuditResult) -> bytes | None:
    """Running mean of the kalman's NIS inside the chi-square funnel of the test."""
    series = result.series
    if KALMAN not in result.estimators or series.nis_count is None:
        return None
    if series.nis_mean is None or not series.nis_count.size:
        return None
    n_y = result.model.controller.n_y
    n = series.nis_count
    mean = series.nis_mean
    lo = 2.0 * scipy.special.gammaincinv(n * n_y / 2.0, ALPHA / 2.0) / n
    hi = 2.0 * scipy.special.gammaincinv(n * n_y / 2.0, 1.0 - ALPHA / 2.0) / n
    fig = _figure((8.6, 3.6))
    ax = fig.add_subplot()
    ax.fill_between(n, lo, hi, color="C2", alpha=0.2, lw=0, label=f"{1 - ALPHA:g} interval")
    ax.plot(n, mean, color="C0", lw=1.2, label=f"running mean NIS of the {KALMAN}")
    ax.axhline(n_y, color="k", ls="--", lw=0.8, label=f"expected: n_y = {n_y}")
    spread = mean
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


def _signal(result: AuditResult, f: EstimatorFinding) -> tuple[str | None, str]:
    """The series drawn for ``f`` (its key in the estimator's traces) and what it is."""
    if f.has_error:
        return "error", "xc − x̂c"
    if f.has_actuator_error:
        return "actuator_error", "u − û (error seen through u)"
    return None, "x̂c"


def _norm_panel(
    ax: Axes,
    result: AuditResult,
    f: EstimatorFinding,
    signal: str | None,
    what: str,
) -> None:
    log, th = result.log, result.theory
    traces = result.series.estimators[f.name]
    stop = f.diverged_at if f.diverged_at is not None else log.samples
    scale = state_scale(result.series.xc_mean_square, th.prior_trace)
    rounding = ROUNDING * scale
    floor = 1e-3 * rounding
    seen: list[FloatArray] = []  # what is drawn, for the y limits
    if signal is not None and stop > 0:
        d = traces["error_norm@log" if signal == "error" else "actuator_norm@log"]
        x, lo, hi = _log_bins(d, stop)
        lo, hi = np.minimum(lo, CEILING), np.minimum(hi, CEILING)
        zeros = bool(np.any(lo == 0.0))
        lo, hi = np.where(lo == 0.0, floor, lo), np.where(hi == 0.0, floor, hi)
        _band(ax, x, lo, hi, d, color="C0", label=f"‖{what}‖")
        seen += [lo, hi]
        if zeros:
            ax.axhline(floor, color="C0", ls=":", lw=0.8, label="exactly 0 (drawn at this level)")
    if f.has_band and "band_norm@log" in traces and stop > 0:
        d = traces["band_norm@log"]
        x, _, theory = _log_bins(d, stop)
        resolved = _resolved(f.final_covariance)
        # an overflowed covariance (a diverging observer) is not drawn at all
        theory = np.where(np.isfinite(theory), np.where(theory == 0.0, floor, theory), np.nan)
        theory = np.minimum(theory, CEILING)
        above = np.where(theory > resolved, theory, np.nan)
        ax.plot(
            x,
            above,
            color="k",
            ls="--",
            lw=0.9,
            label="√tr Σc(k): rms of ‖xc − x̂c‖ under the model",
        )
        if np.any(theory <= resolved):
            below = np.where(theory <= resolved, theory, np.nan)
            ax.plot(
                x,
                below,
                color="grey",
                ls=":",
                lw=0.9,
                label="… at the covariance's rounding level (not resolved)",
            )
        seen.append(theory)
    # the audit's observed leak time uses tr Sigma0_c, or without a plant the log's own
    # mean ||xc||^2: draw the threshold it was measured against
    prior, what_prior = th.prior_trace, "tr Σ0,c"
    if prior is None and result.series.xc_mean_square is not None:
        prior, what_prior = result.series.xc_mean_square, "mean ‖xc‖² of the log"
    if prior is not None and prior > 0 and f.has_error:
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
    if f.has_error and seen and np.nanmin(np.concatenate(seen)) <= 1e3 * rounding:
        ax.axhline(rounding, color="grey", ls="-.", lw=0.8, label="double-precision rounding of xc")
        seen.append(np.array([rounding]))
    if f.observed_leak_time is not None:
        k = f.observed_leak_time
        ax.axvline(k, color="C3", lw=0.8, alpha=0.6, label=f"below the threshold from k = {k}")
    if f.diverged_at is not None:
        ax.axvline(f.diverged_at, color="C3", lw=1.2, label=f"overflow at k = {f.diverged_at}")
    _set_log_limits(ax, seen)
    _time_axis(ax, log.samples, log.sample_time)
    ax.set_ylabel("norm (log scale)")
    ax.set_title(_norm_title(f, what), fontsize=9.5)
    ax.grid(True, which="major", alpha=0.25)
    ax.legend(fontsize=7.5, loc="best")


def _log_bins(d: Decimated, stop: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centres, minima and maxima of the logarithmic bins of ``d`` that start before ``stop``."""
    keep = d.edges[:-1] < stop
    starts, ends = d.edges[:-1][keep], np.minimum(d.edges[1:][keep], stop)
    centre = 0.5 * (starts + ends - 1).astype(np.float64)
    return centre, d.lo[keep, 0], d.hi[keep, 0]


def _band(
    ax: Axes, x: FloatArray, lo: FloatArray, hi: FloatArray, d: Decimated, *, color: str, label: str
) -> None:
    """``lo .. hi`` as a filled envelope, or one line where every bin is one sample."""
    if np.array_equal(lo, hi, equal_nan=True):
        ax.plot(x, hi, color=color, lw=0.9, label=label)
    else:
        ax.fill_between(x, lo, hi, color=color, alpha=0.55, lw=0.5, ec=color, label=label)


def _resolved(final_covariance: FloatArray | None) -> float:
    """The smallest standard deviation the covariance recursion resolves.

    ``Sz`` is accurate to about eps times its largest entry, so ``sqrt(Sc_jj)`` below
    ``sqrt(eps max Sz_ii)`` is rounding: there the recursion stalls (the gain froze)
    while the error itself falls on to eps times ``|xc|``.
    """
    if final_covariance is None:
        return 0.0
    cov = np.asarray(final_covariance)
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
    s = f.summary if f.has_error else f.actuator_summary
    if f.diverged:
        return f"‖{what}‖ grows without bound and overflows at k = {f.diverged_at}"
    if s is not None and s.final_error_rms is not None:
        rel = "" if s.relative_final_error is None else f", relative {s.relative_final_error:.3g}"
        return f"final rms {s.final_error_rms:.3g}{rel} over the last {s.tail_samples} samples"
    if f.has_band:
        return "the log has no controller state: the listener's uncertainty under the model"
    return "the log has no controller state to compare with"


def _components(
    early: Axes,
    later: Axes,
    result: AuditResult,
    f: EstimatorFinding,
    signal: str | None,
    what: str,
) -> None:
    n = result.log.samples
    traces = result.series.estimators[f.name]
    band = traces.get("band") if f.has_band else None
    resolved = _resolved(f.final_covariance)
    centre: Decimated | None = None
    if signal is None:
        values = traces["estimate"]
        names = [f"x̂c{j + 1}" for j in range(values.m)]
        centre = values
        early.set_ylabel("estimate x̂c (band around it)")
    else:
        values = traces[signal]
        actuator = what.startswith("u")
        names = error_labels("u" if actuator else "xc", values.m)
        early.set_ylabel(what.split(" (")[0] + " per component")
        if actuator:
            band = None  # the band is of xc, not of u
    _lines(early, later, values, band, centre, names, n, later=True, resolved=resolved)


def error_labels(signal: str, m: int) -> list[str]:
    """Legend of each error component: ``xc1 − x̂c1`` (state) or ``u1 − û1`` (actuator)."""
    hat = "x̂c" if signal == "xc" else "û"
    return [f"{signal}{j + 1} − {hat}{j + 1}" for j in range(m)]


def _binned(d: Decimated, start: int, stop: int) -> tuple[FloatArray, ...]:
    """``d`` over ``[start, stop)`` in at most :data:`BINS` bins: centres, per-bin minima,
    maxima and means (``(x, lo, hi, mean)``), the samples themselves when they are few."""
    e = d.edges
    b0 = int(np.searchsorted(e, start, side="right")) - 1
    b1 = int(np.searchsorted(e, stop, side="left"))
    b0, b1 = max(b0, 0), max(b1, b0 + 1)
    if d.width == 1 and stop - start <= BINS:
        x = e[b0:b1].astype(np.float64)
        v = d.first[b0:b1]
        return x, v, v, v
    groups = np.unique(np.linspace(b0, b1, min(BINS, b1 - b0) + 1).round().astype(np.int64))
    off = groups[:-1] - b0
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(d.lo[b0:b1], off, axis=0)
        hi = np.fmax.reduceat(d.hi[b0:b1], off, axis=0)
        mean = np.add.reduceat(np.nan_to_num(d.mean[b0:b1]), off, axis=0) / np.diff(groups)[:, None]
    x = 0.5 * (e[groups[:-1]] + e[groups[1:]] - 1).astype(np.float64)
    return x, lo, hi, mean


def _lines(
    early: Axes,
    rest: Axes,
    values: Decimated,
    band: Decimated | None,
    centre: Decimated | None,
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
    if n > start:
        x, lo, hi, _ = _binned(values, start, n)
        if band is not None:
            bx, _, bhi, bmean = _binned(band, start, n)
            mid = np.zeros_like(bhi) if centre is None else _binned(centre, start, n)[3]
    raw = n <= start or (values.width == 1 and n - start <= BINS)
    for j, name in enumerate(names):
        c = f"C{j % 10}"
        early.plot(k, values.head[:head, j], ".-", color=c, lw=0.8, ms=2.5, label=name)
        if n > start:
            if raw:
                rest.plot(x, hi[:, j], color=c, lw=0.9, label=name)
            else:
                rest.fill_between(
                    x, lo[:, j], hi[:, j], color=c, alpha=0.55, lw=0.5, ec=c, label=name
                )
        if band is not None:
            head_mid = np.zeros(head) if centre is None else centre.head[:head, j]
            early.fill_between(
                k,
                head_mid - band.head[:head, j],
                head_mid + band.head[:head, j],
                color=c,
                alpha=0.13,
                lw=0,
            )
            if n > start:
                width = bhi[:, j] if centre is None else bmean[:, j]
                shown = width > resolved
                label = "±√Σc(k)jj" if j == 0 and np.any(shown) else None
                up = np.where(shown, mid[:, j] + width, np.nan)
                down = np.where(shown, mid[:, j] - width, np.nan)
                rest.plot(bx, up, color=c, ls="--", lw=0.7, label=label)
                rest.plot(bx, down, color=c, ls="--", lw=0.7)
    if band is not None:
        early.plot([], [], color="grey", alpha=0.4, lw=6, label="±√Σc(k)jj")
    early.set_title(f"first {head} samples", fontsize=9.5)
    if n <= start:
        _message(rest, f"the log has only {n} samples")
    else:
        span = f"samples {start} … {n - 1}" if later else f"all {n} samples"
        binned = "" if raw else " (min/max per bin)"
        rest.set_title(span + binned, fontsize=9.5)
        rest.set_xlabel("sample k")
        rest.xaxis.set_major_locator(MaxNLocator(5, integer=True))
        rest.grid(True, alpha=0.25)
        if band is not None and np.any(bhi > resolved):
            rest.legend(fontsize=7.5, loc="best")
    early.set_xlabel("sample k")
    early.grid(True, alpha=0.25)
    early.legend(fontsize=7.5, loc="best")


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
    k = f.diverged_at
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
