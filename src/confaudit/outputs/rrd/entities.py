"""The entities of an audit's ``.rrd``: their paths, labels and the values logged under each.

Shared by the writer (:mod:`.write`) and the blueprint (:mod:`.blueprint`), so that the
layout and the data agree by construction. Every entity is a per-sample series of the
audit (:class:`~confaudit.audit.analyse.AuditSeries`, keyed as there), possibly
transformed for display: ``log10_*`` is ``log10`` of a norm (the viewer has no log axis;
an exact zero is drawn at :data:`ZERO_LOG10`) and ``band`` is ``+-sqrt(diag Sc(k))``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from confaudit._validate import FloatArray
from confaudit.outputs._labels import component_labels

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult, EstimatorFinding

ROOT_ESTIMATORS = "/estimators"
VERDICT_ENTITY = "/verdict"
#: ``log10 ||e||`` drawn for an error of exactly zero (double rounding is near -16).
ZERO_LOG10 = -20.0


@dataclass(frozen=True)
class Entity:
    """One entity: its path, the audit series it shows (``owner``: ``log`` or an
    estimator), how the series' rows become the entity's, and its series names."""

    path: str
    owner: str
    series: str
    transform: Callable[[FloatArray], FloatArray]
    labels: Callable[[int], list[str]]


def log10(x: FloatArray) -> FloatArray:
    """``log10`` of a norm column, exact zeros at :data:`ZERO_LOG10`."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log10(x)
    out[x == 0.0] = ZERO_LOG10
    return np.asarray(out, dtype=np.float64)


def plus_minus(x: FloatArray) -> FloatArray:
    return np.hstack([x, -x])


def _same(x: FloatArray) -> FloatArray:
    return x


def names(prefix: str) -> Callable[[int], list[str]]:
    return lambda m: [prefix] if m == 1 else [f"{prefix}[{j + 1}]" for j in range(m)]


def band_labels(m: int) -> list[str]:
    half = m // 2
    return [f"+σ{j + 1}" for j in range(half)] + [f"−σ{j + 1}" for j in range(half)]


def estimator_entities(finding: EstimatorFinding) -> list[Entity]:
    """The entities under ``/estimators/NAME/``, in order."""
    f = finding
    root = f"{ROOT_ESTIMATORS}/{f.name}"
    out: list[Entity] = []

    def add(name: str, series: str, transform=_same, labels=None) -> None:  # type: ignore[no-untyped-def]
        out.append(Entity(f"{root}/{name}", f.name, series, transform, labels or names(name)))

    if f.has_error:
        add("error", "error", labels=names("xc − x̂c"))
        add("log10_error", "error_norm", log10, lambda m: ["log10 ‖xc − x̂c‖"])
    elif f.has_actuator_error:
        add("actuator_error", "actuator_error", labels=names("u − û"))
    if f.has_band:
        add("band", "band", plus_minus, band_labels)
        add("log10_band", "band_norm", log10, lambda m: ["log10 √tr Σc(k)"])
    add("estimate", "estimate", labels=names("x̂c"))
    if f.predictor:
        add("innovation", "innovation", labels=names("r"))
        add("nis", "nis", labels=lambda m: ["NIS"])
    return out


def entities(result: AuditResult) -> list[Entity]:
    """Every time-series entity of ``result``'s recording, in order."""
    y_names = component_labels(result.log, "measurement")
    y_labels = names("y") if y_names is None else (lambda m: list(y_names))
    out = [Entity("/log/y", "log", "y", _same, y_labels)]
    if result.log.has_xc:
        out.append(Entity("/log/xc", "log", "xc", _same, names("xc")))
    for f in result.estimators.values():
        out += estimator_entities(f)
    return out


def entity_names(finding: EstimatorFinding) -> tuple[str, ...]:
    """The entity names under ``/estimators/NAME/`` (see :func:`estimator_entities`)."""
    return tuple(e.path.rsplit("/", 1)[1] for e in estimator_entities(finding))
