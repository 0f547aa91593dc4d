"""The default blueprint sent with the ``.rrd``, so that ``rerun OUT.rrd`` opens readable.

Left: the verdict (the report's text) above the measurements. Right: one tab per
estimator with four time-series views -- the error with its band, ``log10`` of the error
norm against ``log10 sqrt(tr Sc)`` (the viewer has no log axis), the estimate beside the
logged ``xc``, and the innovation with its NIS. A diverged estimator's views get a fixed
y range of a few times the state's size, since its last finite values are near 1e308.

It opens paused (not playing from ``k = 0``, which shows the plots filling up), every
time series view showing the whole log (``k = 0 .. N - 1``, every sample's data whatever
the time cursor), and legends in a corner of their plot, outside the traces' way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from confaudit.outputs._series import state_scale
from confaudit.outputs.rrd.entities import ROOT_ESTIMATORS, VERDICT_ENTITY, entity_names

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult, EstimatorFinding

#: y range of a diverged estimator's linear views, in multiples of the state's size.
DIVERGED_RANGE = 5.0


def blueprint(result: AuditResult) -> Any:
    """The :class:`rerun.blueprint.Blueprint` for ``result``'s recording."""
    import rerun.blueprint as rrb

    left = rrb.Vertical(
        rrb.TextDocumentView(origin=VERDICT_ENTITY, name="verdict"),
        rrb.TimeSeriesView(
            origin="/log/y", name="measurements y", **whole_log(rrb, result.log.samples)
        ),
        row_shares=[3.0, 2.0],
    )
    tabs = [_estimator(rrb, result, f) for f in result.estimators.values()]
    right = (
        rrb.Tabs(*tabs, active_tab=0)
        if tabs
        else rrb.TimeSeriesView(origin="/log", **whole_log(rrb, result.log.samples))
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2.0, 3.0]),
        _time_panel(rrb),
        collapse_panels=False,
    )


def _time_panel(rrb: Any) -> Any:
    """The time panel on ``k``, paused where the blueprint can say so (rerun-sdk 0.41's
    ``TimePanel`` takes ``play_state``; 0.47's has none, the play state being the viewer's)."""
    try:
        return rrb.TimePanel(timeline="k", play_state="paused")
    except TypeError:
        return rrb.TimePanel(timeline="k")


def whole_log(rrb: Any, samples: int) -> dict[str, Any]:
    """The arguments that make a time series view show all of ``k = 0 .. samples - 1``."""
    everything = rrb.VisibleTimeRange(
        "k", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    span = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(seq=0),
        end=rrb.TimeRangeBoundary.absolute(seq=max(samples - 1, 1)),
    )
    return {
        "time_ranges": everything,
        "axis_x": rrb.TimeAxis(view_range=span, zoom_lock=False),
        "plot_legend": rrb.PlotLegend(corner="LeftTop", visible=True),
    }


def _estimator(rrb: Any, result: AuditResult, f: EstimatorFinding) -> Any:
    root = f"{ROOT_ESTIMATORS}/{f.name}"
    have = set(entity_names(f))
    axis = None
    if f.diverged:
        a = DIVERGED_RANGE * state_scale(result.series.xc_mean_square, result.theory.prior_trace)
        axis = rrb.ScalarAxis(range=(-a, a), zoom_lock=False)
    n = result.log.samples
    views = []
    band = "band" in have
    if "error" in have:
        title = f"{f.name}: error xc − x̂c" + (" and its ±√Σc(k) band" if band else "")
        views.append(_view(rrb, title, root, ["error", "band"], have, axis, n))
        title = f"{f.name}: log10 ‖xc − x̂c‖" + (" and log10 √tr Σc(k)" if band else "")
        views.append(_view(rrb, title, root, ["log10_error", "log10_band"], have, None, n))
    elif "actuator_error" in have:
        views.append(_view(rrb, f"{f.name}: u − û", root, ["actuator_error"], have, axis, n))
    estimate = _view(rrb, f"{f.name}: estimate x̂c and logged xc", root, ["estimate"], have, axis, n)
    if result.log.has_xc:
        estimate = rrb.TimeSeriesView(
            name=f"{f.name}: estimate x̂c and logged xc",
            origin="/",
            contents=[f"{root}/estimate", "/log/xc"],
            **({"axis_y": axis} if axis is not None else {}),
            **whole_log(rrb, n),
        )
    views.append(estimate)
    if "innovation" in have:
        views.append(
            _view(
                rrb, f"{f.name}: innovation r and NIS", root, ["innovation", "nis"], have, None, n
            )
        )
    return rrb.Vertical(*views, name=f.name)


def _view(
    rrb: Any, name: str, root: str, entities: list[str], have: set[str], axis: Any, n: int
) -> Any:
    contents = [f"{root}/{e}" for e in entities if e in have]
    extra = {"axis_y": axis} if axis is not None else {}
    return rrb.TimeSeriesView(
        name=name, origin="/", contents=contents, **extra, **whole_log(rrb, n)
    )
