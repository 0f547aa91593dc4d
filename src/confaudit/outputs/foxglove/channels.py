"""The channels of an audit's MCAP file: what the ``.rrd`` shows, as MCAP topics.

One channel per ``.rrd`` entity (:mod:`confaudit.outputs.rrd.entities`, the same names and
values) under :data:`ROOT`, plus copies of the log's channels as the audit replayed them
(on the grid) and the verdict::

    /audit/verdict                          foxglove.Log: the audit's summary, at t0
    /audit/log/y, /audit/log/xc, /audit/log/u   the replayed measurement, the logged
                                            controller state and actuator (on the grid)
    /audit/estimators/NAME/ENTITY           error, band (+sigma then -sigma), estimate,
                                            log10_error, log10_band, innovation, nis,
                                            actuator_error, as in the ``.rrd``

Every trace message is ``{"timestamp": {"sec", "nsec"}, "k": k, "values": [...]}`` at the
log time of grid point ``k`` (``t0 + round(k Ts)``), so the file lines up with the log it
audits; a row with a NaN (a gap) or an infinite value (a diverged estimate) has empty
``values`` and the indices of those entries in ``"missing"`` (what the ``.rrd`` logs as
an empty batch; JSON has no NaN, and Foxglove's parser takes no ``null`` in a number
array).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import OutputError
from confaudit.logs.logdata import LogData, Role, SourceInfo
from confaudit.maths.blockstats import norm_rows
from confaudit.maths.estimators.replay import PredictorTrace
from confaudit.outputs.rrd.entities import ROOT_ESTIMATORS, entity_names, log10

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult, EstimatorFinding

ROOT = "/audit"
VERDICT_TOPIC = f"{ROOT}/verdict"
LOG_ROOT = f"{ROOT}/log"
#: What each entity's components are called (the ``.rrd``'s labels, plain text).
_ENTITY_LABELS = {
    "error": "xc - xc^",
    "estimate": "xc^",
    "actuator_error": "u - u^",
    "innovation": "r",
    "log10_error": "log10 |xc - xc^|",
    "log10_band": "log10 sqrt tr Sc(k)",
    "nis": "NIS",
}


@dataclass(frozen=True, eq=False)
class Trace:
    """One channel of numbers: ``values[k]`` is the message at grid point ``k``."""

    topic: str
    #: ``None`` from :func:`traces` without ``values`` (what a layout needs).
    values: FloatArray | None
    labels: tuple[str, ...]
    units: tuple[str, ...]
    #: The ``.rrd`` entity the channel mirrors.
    entity: str


def estimator_topic(name: str, entity: str) -> str:
    return f"{ROOT}{ROOT_ESTIMATORS}/{name}/{entity}"


def traces(result: AuditResult, *, values: bool = True) -> list[Trace]:
    """The audit's channels of numbers, in the order they are written (``values``: with
    their per-sample values, which only an audit that kept its traces has).

    Raises
    ------
    OutputError
        ``values`` of an audit that kept no per-sample traces.
    """
    log = result.log
    if values and not (
        isinstance(log, LogData) and all(f.trace is not None for f in result.estimators.values())
    ):
        raise OutputError(
            "the audit MCAP holds every sample of every trace: audit with keep_traces=True"
        )
    out: list[Trace] = []
    widths: tuple[tuple[str, Role, int | None], ...] = (
        ("y", "measurement", log.n_y),
        ("xc", "controller_state", log.n_xc),
        ("u", "actuator", log.n_u),
    )
    for key, role, m in widths:
        if m is None:
            continue
        labels, units = _log_labels(log.sources, role, key, m)
        v = np.asarray(getattr(log, key)) if values else None
        out.append(Trace(f"{LOG_ROOT}/{key}", v, labels, units, f"/log/{key}"))
    for name, f in result.estimators.items():
        for entity in entity_names(f):
            v = _values(f, entity) if values else None
            m = _width(entity, result) if v is None else int(v.shape[1])
            out.append(
                Trace(
                    estimator_topic(name, entity),
                    v,
                    _entity_labels(entity, m),
                    ("",) * m,
                    f"{ROOT_ESTIMATORS}/{name}/{entity}",
                )
            )
    return out


def _values(f: EstimatorFinding, entity: str) -> FloatArray:
    """The ``N x m`` values of ``/estimators/NAME/entity`` (as the ``.rrd``'s full detail)."""
    t = f.trace
    assert t is not None

    def norm(a: FloatArray) -> FloatArray:
        a = np.ascontiguousarray(a, dtype=np.float64)
        out = np.empty(a.shape[0])
        norm_rows(a, out)
        return log10(out)[:, None]

    if entity == "error" and f.error is not None:
        return np.asarray(f.error, dtype=np.float64)
    if entity == "log10_error" and f.error is not None:
        return norm(f.error)
    if entity == "actuator_error" and f.actuator_error is not None:
        return np.asarray(f.actuator_error, dtype=np.float64)
    if entity == "band" and f.band is not None:
        band = np.asarray(f.band, dtype=np.float64)
        return np.hstack([band, -band])
    if entity == "log10_band" and f.band is not None:
        return norm(f.band)
    if entity == "estimate":
        return np.asarray(t.xc_hat, dtype=np.float64)
    if isinstance(t, PredictorTrace):
        if entity == "innovation":
            return np.asarray(t.innovation, dtype=np.float64)
        if entity == "nis":
            return np.asarray(t.nis, dtype=np.float64)[:, None]
    raise KeyError(f"{f.name} has no entity {entity!r}")


def _width(entity: str, result: AuditResult) -> int:
    """Columns of an entity, from the model and the attacker's taps."""
    if entity in ("log10_error", "log10_band", "nis"):
        return 1
    c, a = result.model.controller, result.access
    if entity == "innovation":
        return c.n_y if a.is_paper(c.n_y) else len(a.sensors) + len(a.actuators)
    if entity == "actuator_error":
        return c.n_u or 0
    return 2 * c.n_c if entity == "band" else c.n_c


def _log_labels(
    sources: tuple[SourceInfo, ...], role: Role, key: str, m: int
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The reader's component labels and units of ``role`` (several measurement topics
    side by side), or ``key[i]``."""
    labels: list[str] = []
    units: list[str] = []
    for s in sources:
        if s.role == role:
            w = s.width
            labels += list(s.labels) if len(s.labels) == w else [f"{key}[{i}]" for i in range(w)]
            units += list(s.units) if len(s.units) == w else [""] * w
    if len(labels) != m:
        labels = [key] if m == 1 else [f"{key}[{i}]" for i in range(m)]
        units = [""] * m
    return tuple(labels), tuple(units)


def _entity_labels(entity: str, m: int) -> tuple[str, ...]:
    if entity == "band":
        half = m // 2
        return tuple([f"+sigma[{j}]" for j in range(half)] + [f"-sigma[{j}]" for j in range(half)])
    base = _ENTITY_LABELS.get(entity, entity)
    return (base,) if m == 1 else tuple(f"{base}[{j}]" for j in range(m))
