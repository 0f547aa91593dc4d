"""``confaudit identify``: from a log to a model file, around :mod:`confaudit.maths.identify`.

Reads ``y``, ``xc`` (and ``u`` when the log has it) with :func:`read_log`, decides the
operating point (given; estimated; else the log's metadata ``y_offset``, else its
``model.toml`` attachment's, else zero), runs :func:`identify_controller`, and builds the
model: controller-only (``sample_time`` from the log), or merged with the plant of a
given model file (then ``Cc, Dc`` must have been identified, i.e. the log needs ``u``).
The numerics are in :mod:`confaudit.maths.identify`; this module only wires files to them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, LogError
from confaudit.maths.identify import Identification, identify_controller
from confaudit.model.records import Controller
from confaudit.workflows._identify import (
    Identified,
    OffsetSource,
    model_of,
    operating_point,
    plant_to_merge,
)
from confaudit.workflows.audit_file import Selection, read_for_model
from confaudit.workflows.identify_fit import FitCheck, check_fit

__all__ = ["LogIdentification", "OffsetSource", "identify_log"]


@dataclass(frozen=True, eq=False)
class LogIdentification(Identified[Identification, OffsetSource]):
    """An identification run on a log, and the model it gives."""

    made_by = "Identified by confaudit identify"

    #: With ``u`` in the log: how well the model, run free from ``y`` alone, reproduces it
    #: (in-sample: the least squares used every sample, with the logged ``xc``).
    check: FitCheck | None = None

    def check_lines(self) -> list[str]:
        if self.check is None:
            return []
        return [*self.check.lines()[:1], *(f"WARNING: {w}" for w in self.check.warnings())]

    def fit_lines(self) -> list[str]:
        r = self.result
        out = (
            f"output equation u = Cc xc + Dc (y - y_offset): relative residual "
            f"{r.residual_output:.3g}"
            if r.residual_output is not None
            else "output equation: not identified (the log has no u): Cc, Dc left out"
        )
        return [
            "State equation xc(k+1) = Ac xc(k) + Bc (y(k) - y_offset): relative residual "
            f"{r.residual_state:.3g} over {r.rows_used} sample pairs.",
            out + ".",
            f"Scaled condition number of the regression {r.condition_number:.4g}; "
            f"rho(Ac) = {r.controller_spectral_radius!r}.",
        ]

    def to_json(self) -> dict[str, Any]:
        r = self.result

        def m(a: FloatArray | None) -> list[list[float]] | None:
            return None if a is None else np.asarray(a).tolist()

        return {
            "log": self.log_path,
            "samples": self.log.samples,
            "sample_time": self.log.sample_time,
            "rows_used": r.rows_used,
            "y_offset": r.y_offset.tolist(),
            "y_offset_source": self.offset_source,
            "residual_state": r.residual_state,
            "residual_output": r.residual_output,
            "condition_number": r.condition_number,
            "controller_spectral_radius": r.controller_spectral_radius,
            "Ac": m(r.Ac),
            "Bc": m(r.Bc),
            "Cc": m(r.Cc),
            "Dc": m(r.Dc),
            "plant": self.plant_source,
            **({} if self.check is None else self.check.to_json()),
        }


def identify_log(
    path: str | os.PathLike[str],
    *,
    selection: Selection | None = None,
    y_offset: tuple[float, ...] | None = None,
    estimate_offset: bool = False,
    plant_model: str | os.PathLike[str] | None = None,
) -> LogIdentification:
    """Identify the controller of the log at ``path`` (see module docstring).

    Raises
    ------
    LogError
        The log is unreadable or has no controller state.
    IdentificationError
        The data do not determine the matrices, or ``plant_model`` needs ``Cc, Dc`` that
        the log cannot give (no ``u``).
    ModelError
        ``plant_model`` is unusable or does not fit the identified controller.
    """
    plant_of = plant_to_merge(y_offset, estimate_offset, plant_model)
    log = read_for_model(path, None, selection or Selection())
    if log.xc is None:
        raise LogError(
            f"{path}: the log has no controller state (no /controller/xc): "
            "nothing to identify the controller from",
            fix="controller_state",
        )
    offset, source = operating_point(log, y_offset, estimate_offset, attachment=True)
    result = identify_controller(log.y, log.xc, log.u, y_offset=offset)
    known_offset = source != "none"
    ctrl = Controller(
        result.Ac,
        result.Bc,
        result.Cc,
        result.Dc,
        y_offset=result.y_offset if known_offset else None,
    )
    if plant_of is not None and result.Cc is None:
        raise IdentificationError(
            "merging with a plant needs Cc and Dc, which need the actuator signal u "
            "in the log (none found)",
            parameter="plant",
            fix="actuator",
        )
    check = None
    if log.u is not None and result.Cc is not None and result.Dc is not None:
        # the regression saw xc at every sample; the free run sees y alone, as an audit does
        check = check_fit(
            log,
            log.u,
            (result.Ac, result.Bc, result.Cc, result.Dc, result.y_offset),
            validation=0.0,
            split=log.samples,
            offset_estimated=source == "estimated",
        )
    name = f"controller identified from {Path(path).name}"
    model, plant_source = model_of(ctrl, name, log, plant_of, plant_model)
    return LogIdentification(str(path), log, result, source, model, plant_source, check)
