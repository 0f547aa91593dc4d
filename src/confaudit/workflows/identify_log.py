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
from typing import Any, Literal

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, LogError, ModelError
from confaudit.logs.read import LogData
from confaudit.maths.identify import Identification, identify_controller
from confaudit.model.file import dumps_model, loads_model, open_model
from confaudit.model.records import Controller, Model
from confaudit.workflows.audit_file import Selection, read_for_model

OffsetSource = Literal["given", "estimated", "log metadata", "model.toml attachment", "none"]

_OFFSET_TEXT: dict[OffsetSource, str] = {
    "given": "given",
    "estimated": "estimated with the matrices",
    "log metadata": "from the log's metadata",
    "model.toml attachment": "from the log's model.toml attachment",
    "none": "none known, zero used",
}


@dataclass(frozen=True, eq=False)
class LogIdentification:
    """An identification run on a log, and the model it gives."""

    log_path: str
    log: LogData
    result: Identification
    offset_source: OffsetSource
    model: Model
    plant_source: str | None

    def header(self) -> str:
        """The comment block at the top of the written model file."""
        r, log = self.result, self.log
        out = (
            f"output equation u = Cc xc + Dc (y - y_offset): relative residual "
            f"{r.residual_output:.3g}"
            if r.residual_output is not None
            else "output equation: not identified (the log has no u): Cc, Dc left out"
        )
        lines = [
            f"Identified by confaudit identify from {Path(self.log_path).name} "
            f"({log.samples} samples, Ts = {log.sample_time!r} s from {log.sample_time_source}).",
            "State equation xc(k+1) = Ac xc(k) + Bc (y(k) - y_offset): relative residual "
            f"{r.residual_state:.3g} over {r.rows_used} sample pairs.",
            out + ".",
            f"Scaled condition number of the regression {r.condition_number:.4g}; "
            f"rho(Ac) = {r.controller_spectral_radius!r}.",
            f"y_offset: {_OFFSET_TEXT[self.offset_source]}.",
        ]
        if self.plant_source is not None:
            lines.append(f"Plant from {self.plant_source}.")
        return "\n".join(lines)

    def text(self) -> str:
        """The model file: header comment, then the canonical model."""
        return dumps_model(self.model, self.header())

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
    if y_offset is not None and estimate_offset:
        raise IdentificationError(
            "an offset was given and its estimate asked for: choose one", parameter="y_offset"
        )
    sel = selection or Selection()
    plant_of: Model | None = None
    if plant_model is not None:
        plant_of, plant_path = open_model(plant_model)
        if plant_of.plant is None:
            raise ModelError(
                f"{plant_path}: merging needs a model file with a [plant] table", parameter="plant"
            )
    log = read_for_model(path, None, sel)
    if log.xc is None:
        raise LogError(
            f"{path}: the log has no controller state (no /controller/xc): "
            "nothing to identify the controller from",
            fix="controller_state",
        )
    n_y = int(log.y.shape[1])
    offset, source = _offset(log, y_offset, estimate_offset, n_y)
    result = identify_controller(log.y, log.xc, log.u, y_offset=offset)
    known_offset = source != "none"
    ctrl = Controller(
        result.Ac,
        result.Bc,
        result.Cc,
        result.Dc,
        y_offset=result.y_offset if known_offset else None,
    )
    name = f"controller identified from {Path(path).name}"
    if plant_of is None:
        return LogIdentification(
            str(path), log, result, source, Model(log.sample_time, ctrl, None, name), None
        )
    if result.Cc is None:
        raise IdentificationError(
            "merging with a plant needs Cc and Dc, which need the actuator signal u "
            "in the log (none found)",
            parameter="plant",
            fix="actuator",
        )
    ts = plant_of.sample_time
    if abs(ts - log.sample_time) > 1e-9 * ts:
        raise ModelError(
            f"the plant model's sample_time {ts!r} differs from the log's {log.sample_time!r}",
            parameter="plant",
        )
    title = f"{plant_of.name or Path(plant_model or '').name}, with the {name}"
    merged = Model(ts, ctrl, plant_of.plant, title)
    return LogIdentification(str(path), log, result, source, merged, str(plant_model))


def _offset(
    log: LogData, given: tuple[float, ...] | None, estimate: bool, n_y: int
) -> tuple[FloatArray | None, OffsetSource]:
    if estimate:
        return None, "estimated"
    if given is not None:
        values = list(given) * n_y if len(given) == 1 else list(given)
        if len(values) != n_y:
            raise IdentificationError(
                f"{len(given)} values for {n_y} channels of y", parameter="y_offset"
            )
        return np.array(values, dtype=np.float64), "given"
    stated = log.y_offset
    if stated is not None:
        return np.array(stated), "log metadata"
    if log.model_toml is not None:
        try:
            attached = loads_model(log.model_toml).controller.y_offset
        except ModelError:
            attached = None
        if attached is not None:
            return np.array(attached), "model.toml attachment"
    return np.zeros(n_y), "none"
