"""``confaudit identify --from-io``: a controller realized from a log's ``y`` and ``u`` alone.

The eavesdropper's view: no controller state, no model. Reads ``y`` and ``u`` by
streaming passes (:func:`read_streaming`: the memory of the arrays, not of the file),
decides the operating point (given; else the log's metadata
``y_offset``; else estimated with the matrices; ``estimate_offset`` forces the
estimate), runs :func:`realize_controller` on the log but its validation part (the last
``validation`` fraction, :mod:`confaudit.workflows.identify_fit`), validates the result
there by a free-run simulation of ``u``, and builds a controller-only model with
``state_basis = "identified"`` (or merged with the plant of a given model file). The
log's ``model.toml`` attachment is never read: the attacker has none. The numerics are
in :mod:`confaudit.maths.realization`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, LogError
from confaudit.maths.realization import Realization, realize_controller
from confaudit.model.records import Controller
from confaudit.workflows._identify import (
    Identified,
    IoOffsetSource,
    model_of,
    operating_point,
    plant_to_merge,
)
from confaudit.workflows.audit_file import Selection, read_streaming
from confaudit.workflows.identify_fit import VALIDATION, FitCheck, check_fit, split_point

__all__ = ["IoIdentification", "IoOffsetSource", "identify_io_log"]


@dataclass(frozen=True, eq=False)
class IoIdentification(Identified[Realization, IoOffsetSource]):
    """A realization found from a log's ``y`` and ``u``, and the model it gives."""

    made_by = "Realized by confaudit identify --from-io"

    #: How well the model reproduces ``u`` on the part of the log it was not fitted on.
    check: FitCheck

    def check_lines(self) -> list[str]:
        return [*self.check.lines()[:1], *(f"WARNING: {w}" for w in self.check.warnings())]

    def fit_lines(self) -> list[str]:
        r = self.result
        sv = ", ".join(f"{v:.3g}" for v in r.singular_values[: r.order + 2])
        return [
            f"Deterministic MOESP, {r.block_rows} block rows, {r.windows} windows; order "
            f"{r.order} ({'given' if r.order_given else 'at the largest singular-value gap'}; "
            f"singular values {sv}).",
            f"Relative residual {r.residual:.3g}; rho(Ac) = {r.controller_spectral_radius!r}.",
            "The state basis is the realization's, not the true controller's: compare u, "
            "never xc entrywise.",
        ]

    def to_json(self) -> dict[str, Any]:
        r = self.result

        def m(a: FloatArray) -> list[list[float]]:
            out: list[list[float]] = np.asarray(a).tolist()
            return out

        return {
            "log": self.log_path,
            "method": "moesp",
            "samples": self.log.samples,
            "sample_time": self.log.sample_time,
            "order": r.order,
            "order_given": r.order_given,
            "order_gap": r.order_gap if np.isfinite(r.order_gap) else None,
            "singular_values": r.singular_values.tolist(),
            "block_rows": r.block_rows,
            "windows": r.windows,
            "condition_number": r.condition_number,
            "residual": r.residual,
            "y_offset": r.y_offset.tolist(),
            "y_offset_source": self.offset_source,
            "controller_spectral_radius": r.controller_spectral_radius,
            "Ac": m(r.Ac),
            "Bc": m(r.Bc),
            "Cc": m(r.Cc),
            "Dc": m(r.Dc),
            "markov_parameters": m(r.markov(2 * r.order + 1).reshape(2 * r.order + 1, -1)),
            "plant": self.plant_source,
            **self.check.to_json(),
        }


def identify_io_log(
    path: str | os.PathLike[str],
    *,
    selection: Selection | None = None,
    y_offset: tuple[float, ...] | None = None,
    estimate_offset: bool = False,
    order: int | None = None,
    plant_model: str | os.PathLike[str] | None = None,
    validation: float = VALIDATION,
) -> IoIdentification:
    """Realize the controller of the log at ``path`` from ``y`` and ``u`` (module docstring).

    The controller is realized from the samples before the last ``validation`` fraction
    of the log and validated on that fraction (``0``: realized and validated on the whole
    log).

    Raises
    ------
    LogError
        The log is unreadable or has no actuator signal.
    IdentificationError
        Too few samples, a non-exciting log, or an order the data cannot give.
    ModelError
        ``plant_model`` is unusable or does not fit.
    """
    plant_of = plant_to_merge(y_offset, estimate_offset, plant_model)
    log = read_streaming(path, selection or Selection())
    if log.u is None:
        raise LogError(
            f"{path}: the log has no actuator signal (no /controller/u): a controller is "
            "realized from its input y and its output u",
            fix="actuator",
        )
    offset, source = operating_point(log, y_offset, estimate_offset, attachment=False)
    split = split_point(log.samples, validation)
    try:
        result = realize_controller(log.y[:split], log.u[:split], y_offset=offset, order=order)
    except IdentificationError as e:
        if split >= log.samples or e.parameter is not None:
            raise
        raise IdentificationError(
            f"{e.detail}; realized from samples [0, {split}) of {log.samples}, the rest "
            "validates it: a smaller validation fraction (or 0) leaves more to realize from",
            fix=e.fix or "validation",
        ) from e
    check = check_fit(
        log,
        log.u,
        (result.Ac, result.Bc, result.Cc, result.Dc, result.y_offset),
        validation=validation,
        split=split,
        offset_estimated=result.offset_estimated,
    )
    ctrl = Controller(
        result.Ac, result.Bc, result.Cc, result.Dc, None, result.y_offset, "identified"
    )
    name = f"controller realized from y and u of {Path(path).name}"
    model, plant_source = model_of(ctrl, name, log, plant_of, plant_model)
    return IoIdentification(str(path), log, result, source, model, plant_source, check)
