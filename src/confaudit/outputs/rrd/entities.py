"""The entities of an audit's ``.rrd``: their paths and the values logged under each.

Shared by the writer (:mod:`.write`) and the blueprint (:mod:`.blueprint`), so that the
layout and the data agree by construction.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from confaudit._validate import FloatArray
from confaudit.maths.estimators.replay import PredictorTrace
from confaudit.outputs._series import row_norm

if TYPE_CHECKING:
    from confaudit.audit.core import EstimatorFinding

ROOT_ESTIMATORS = "/estimators"
VERDICT_ENTITY = "/verdict"
#: ``log10 ||e||`` drawn for an error of exactly zero (double rounding is near -16).
ZERO_LOG10 = -20.0
#: Entities derived for display only (the viewer has no log axis).
DISPLAY_ONLY = frozenset({"log10_error", "log10_band"})


def entity_names(finding: EstimatorFinding) -> tuple[str, ...]:
    """The entities logged under ``/estimators/NAME/``, in order (see module docstring)."""
    f = finding
    names: list[str] = []
    if f.error is not None:
        names += ["error", "log10_error"]
    elif f.actuator_error is not None:
        names.append("actuator_error")
    if f.band is not None:
        names += ["band", "log10_band"]
    names.append("estimate")
    if isinstance(f.trace, PredictorTrace):
        names += ["innovation", "nis"]
    return tuple(names)


def entity_values(finding: EstimatorFinding, name: str) -> FloatArray:
    """The ``N x m`` array logged as ``/estimators/NAME/name``."""
    f = finding
    if name == "error" and f.error is not None:
        return np.asarray(f.error, dtype=np.float64)
    if name == "log10_error" and f.error is not None:
        return _log10(row_norm(np.asarray(f.error, dtype=np.float64)))[:, None]
    if name == "actuator_error" and f.actuator_error is not None:
        return np.asarray(f.actuator_error, dtype=np.float64)
    if name == "band" and f.band is not None:
        band = np.asarray(f.band, dtype=np.float64)
        return np.hstack([band, -band])
    if name == "log10_band" and f.band is not None:
        return _log10(row_norm(np.asarray(f.band, dtype=np.float64)))[:, None]
    if name == "estimate":
        return np.asarray(f.trace.xc_hat, dtype=np.float64)
    if isinstance(f.trace, PredictorTrace):
        if name == "innovation":
            return np.asarray(f.trace.innovation, dtype=np.float64)
        if name == "nis":
            return np.asarray(f.trace.nis, dtype=np.float64)[:, None]
    raise KeyError(f"{f.name} has no entity {name!r}")


def _log10(x: FloatArray) -> FloatArray:
    with np.errstate(divide="ignore"):
        out = np.log10(x)
    out[x == 0.0] = ZERO_LOG10
    return np.asarray(out, dtype=np.float64)
