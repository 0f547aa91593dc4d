"""``audit --foxglove-layout OUT.json``: a Foxglove layout with the ``.rrd`` blueprint's plots.

The same arrangement as :mod:`confaudit.outputs.rrd.blueprint`: on the left the verdict
(a Log panel on ``/audit/verdict``) above the measurements; on the right one tab per
estimator with its error and band, ``log10`` of the error norm against ``log10 sqrt(tr
Sc)``, the estimate beside the logged ``xc``, and the innovation with its NIS. A diverged
estimator's linear plots get the blueprint's fixed y range. Every path names a topic of
the audit's MCAP file (:mod:`.channels`), so the layout works on that file alone or
beside the log. The format is Foxglove's layout JSON (``configById``, a mosaic
``layout`` tree of ``first``/``second``/``direction``).
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Any

from confaudit import _atomic
from confaudit.outputs._series import state_scale
from confaudit.outputs.foxglove.channels import VERDICT_TOPIC, Trace, estimator_topic, traces
from confaudit.outputs.rrd.blueprint import DIVERGED_RANGE

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult, EstimatorFinding

#: The config keys of a panel's title: Foxglove's, then Lichtblick's.
PANEL_TITLE_KEYS = ("foxglovePanelTitle", "lichtblickPanelTitle")


def foxglove_layout(result: AuditResult) -> dict[str, Any]:
    """The layout for ``result``'s MCAP file (:func:`confaudit.outputs.foxglove.write`)."""
    chans = {c.topic: c for c in traces(result, values=False)}
    panels = _Panels()
    verdict = panels.add(
        "RosOut", {"searchTerms": [], "minLogLevel": 1, "topicToRender": VERDICT_TOPIC}
    )
    measurements = panels.plot("measurements y", [chans["/audit/log/y"]])
    left = _split(verdict, measurements, "column", 60.0)
    tabs = [
        {"title": name, "layout": _stack(_estimator(panels, result, f, chans))}
        for name, f in result.estimators.items()
    ]
    right = panels.add("Tab", {"activeTabIdx": 0, "tabs": tabs}) if tabs else measurements
    return {
        "configById": panels.config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": _split(left, right, "row", 40.0),
    }


def write_foxglove_layout(result: AuditResult, path: str | os.PathLike[str]) -> None:
    """Write :func:`foxglove_layout` to ``path`` atomically."""
    _atomic.write_text(path, json.dumps(foxglove_layout(result), indent=2) + "\n")


def layout_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a layout names (plot paths up to their first ``.``, Log topics)."""
    out: set[str] = set()
    for config in layout["configById"].values():
        for p in config.get("paths", []):
            out.add(p["value"].split(".", 1)[0])
        if "topicToRender" in config:
            out.add(config["topicToRender"])
    return out


class _Panels:
    def __init__(self) -> None:
        self.config: dict[str, Any] = {}

    def add(self, kind: str, config: dict[str, Any]) -> str:
        pid = f"{kind}!confaudit{len(self.config)}"
        self.config[pid] = config
        return pid

    def plot(self, title: str, chans: list[Trace], y_range: float | None = None) -> str:
        paths = [
            {
                "value": f"{c.topic}.values[{i}]",
                "enabled": True,
                "timestampMethod": "receiveTime",
                "label": label + (f" [{unit}]" if unit else ""),
            }
            for c in chans
            for i, (label, unit) in enumerate(zip(c.labels, c.units, strict=True))
        ]
        # the current Plot panel's keys (its default config); the title under the key
        # each viewer reads: Foxglove's, and Lichtblick's (its open-source fork)
        config: dict[str, Any] = {
            PANEL_TITLE_KEYS[0]: title,
            PANEL_TITLE_KEYS[1]: title,
            "paths": paths,
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "showPlotValuesInLegend": False,
            "isSynced": True,
            "xAxisVal": "timestamp",
            "sidebarDimension": 240,
        }
        if y_range is not None:
            config["minYValue"], config["maxYValue"] = -y_range, y_range
        return self.add("Plot", config)


def _estimator(
    panels: _Panels, result: AuditResult, f: EstimatorFinding, chans: dict[str, Trace]
) -> list[str]:
    def have(*entities: str) -> list[Trace]:
        return [chans[t] for e in entities if (t := estimator_topic(f.name, e)) in chans]

    y_range = None
    if f.diverged:
        y_range = DIVERGED_RANGE * state_scale(
            result.series.xc_mean_square, result.theory.prior_trace
        )
    views = []
    band = bool(have("band"))
    if have("error"):
        title = f"{f.name}: error xc - xc^" + (" and its +-sqrt Sc(k) band" if band else "")
        views.append(panels.plot(title, have("error", "band"), y_range))
        title = f"{f.name}: log10 |xc - xc^|" + (" and log10 sqrt tr Sc(k)" if band else "")
        views.append(panels.plot(title, have("log10_error", "log10_band")))
    elif have("actuator_error"):
        views.append(panels.plot(f"{f.name}: u - u^", have("actuator_error"), y_range))
    logged = [chans["/audit/log/xc"]] if "/audit/log/xc" in chans else []
    views.append(
        panels.plot(f"{f.name}: estimate xc^ and logged xc", have("estimate") + logged, y_range)
    )
    if have("innovation"):
        views.append(panels.plot(f"{f.name}: innovation r and NIS", have("innovation", "nis")))
    return views


def _split(first: Any, second: Any, direction: str, percent: float) -> dict[str, Any]:
    return {"first": first, "second": second, "direction": direction, "splitPercentage": percent}


def _stack(views: list[str]) -> Any:
    """Views one above the other, in equal shares."""
    if len(views) == 1:
        return views[0]
    return _split(views[0], _stack(views[1:]), "column", 100.0 / len(views))
