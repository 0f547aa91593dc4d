"""The default blueprint sent with the ``.rrd``, so that ``rerun OUT.rrd`` opens readable.

Left: the verdict (the report's text) above the measurements. Right: one tab per
estimator with four time-series views -- the error with its band, ``log10`` of the error
norm against ``log10 sqrt(tr Sc)`` (the viewer has no log axis), the estimate beside the
logged ``xc``, and the innovation with its NIS. A diverged estimator's views get a fixed
y range of a few times the state's size, since its last finite values are near 1e308.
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
        rrb.TimeSeriesView(origin="/log/y", name="measurements y"),
        row_shares=[3.0, 2.0],
    )
    tabs = [_estimator(rrb, result, f) for f in result.estimators.values()]
    right = rrb.Tabs(*tabs, active_tab=0) if tabs else rrb.TimeSeriesView(origin="/log")
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2.0, 3.0]),
        rrb.TimePanel(timeline="k"),
        collapse_panels=False,
    )


def _estimator(rrb: Any, result: AuditResult, f: EstimatorFinding) -> Any:
    root = f"{ROOT_ESTIMATORS}/{f.name}"
    have = set(entity_names(f))
    axis = None
    if f.diverged:
        a = DIVERGED_RANGE * state_scale(result.log.xc, result.theory.prior_trace)
        axis = rrb.ScalarAxis(range=(-a, a), zoom_lock=False)
    views = []
    band = "band" in have
    if "error" in have:
        title = f"{f.name}: error xc − x̂c" + (" and its ±√Σc(k) band" if band else "")
        views.append(_view(rrb, title, root, ["error", "band"], have, axis))
        title = f"{f.name}: log10 ‖xc − x̂c‖" + (" and log10 √tr Σc(k)" if band else "")
        views.append(_view(rrb, title, root, ["log10_error", "log10_band"], have, None))
    elif "actuator_error" in have:
        views.append(_view(rrb, f"{f.name}: u − û", root, ["actuator_error"], have, axis))
    estimate = _view(rrb, f"{f.name}: estimate x̂c and logged xc", root, ["estimate"], have, axis)
    if result.log.xc is not None:
        estimate = rrb.TimeSeriesView(
            name=f"{f.name}: estimate x̂c and logged xc",
            origin="/",
            contents=[f"{root}/estimate", "/log/xc"],
            **({"axis_y": axis} if axis is not None else {}),
        )
    views.append(estimate)
    if "innovation" in have:
        views.append(
            _view(rrb, f"{f.name}: innovation r and NIS", root, ["innovation", "nis"], have, None)
        )
    return rrb.Vertical(*views, name=f.name)


def _view(rrb: Any, name: str, root: str, entities: list[str], have: set[str], axis: Any) -> Any:
    contents = [f"{root}/{e}" for e in entities if e in have]
    extra = {"axis_y": axis} if axis is not None else {}
    return rrb.TimeSeriesView(name=name, origin="/", contents=contents, **extra)
