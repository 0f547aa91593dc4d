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
audits; a NaN (a gap) or an infinite value (a diverged estimate) is ``null``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from confaudit._validate import FloatArray
from confaudit.logs.logdata import Role, SourceInfo
from confaudit.outputs.rrd.entities import ROOT_ESTIMATORS, entity_names, entity_values

if TYPE_CHECKING:
    from confaudit.audit.core import AuditResult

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
    values: FloatArray
    labels: tuple[str, ...]
    units: tuple[str, ...]
    #: The ``.rrd`` entity the channel mirrors.
    entity: str


def estimator_topic(name: str, entity: str) -> str:
    return f"{ROOT}{ROOT_ESTIMATORS}/{name}/{entity}"


def traces(result: AuditResult) -> list[Trace]:
    """The audit's channels of numbers, in the order they are written."""
    log = result.log
    out: list[Trace] = []
    roles: tuple[tuple[str, Role, FloatArray | None], ...] = (
        ("y", "measurement", log.y),
        ("xc", "controller_state", log.xc),
        ("u", "actuator", log.u),
    )
    for key, role, values in roles:
        if values is None:
            continue
        m = int(values.shape[1])
        labels, units = _log_labels(log.sources, role, key, m)
        out.append(Trace(f"{LOG_ROOT}/{key}", np.asarray(values), labels, units, f"/log/{key}"))
    for name, f in result.estimators.items():
        for entity in entity_names(f):
            values = entity_values(f, entity)
            m = int(values.shape[1])
            out.append(
                Trace(
                    estimator_topic(name, entity),
                    values,
                    _entity_labels(entity, m),
                    ("",) * m,
                    f"{ROOT_ESTIMATORS}/{name}/{entity}",
                )
            )
    return out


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
