"""``confaudit identify --from-io``: a controller realized from a log's ``y`` and ``u`` alone.

The eavesdropper's view: no controller state, no model. Reads ``y`` and ``u`` with
:func:`read_log`, decides the operating point (given; else the log's metadata
``y_offset``; else estimated with the matrices; ``estimate_offset`` forces the
estimate), runs :func:`realize_controller`, and builds a controller-only model with
``state_basis = "identified"`` (or merged with the plant of a given model file). The
log's ``model.toml`` attachment is never read: the attacker has none. The numerics are
in :mod:`confaudit.maths.realization`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import LogError
from confaudit.maths.realization import Realization, realize_controller
from confaudit.model.records import Controller
from confaudit.workflows._identify import (
    Identified,
    IoOffsetSource,
    model_of,
    operating_point,
    plant_to_merge,
)
from confaudit.workflows.audit_file import Selection, read_for_model

__all__ = ["IoIdentification", "IoOffsetSource", "identify_io_log"]


class IoIdentification(Identified[Realization, IoOffsetSource]):
    """A realization found from a log's ``y`` and ``u``, and the model it gives."""

    made_by = "Realized by confaudit identify --from-io"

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
        }


def identify_io_log(
    path: str | os.PathLike[str],
    *,
    selection: Selection | None = None,
    y_offset: tuple[float, ...] | None = None,
    estimate_offset: bool = False,
    order: int | None = None,
    plant_model: str | os.PathLike[str] | None = None,
) -> IoIdentification:
    """Realize the controller of the log at ``path`` from ``y`` and ``u`` (module docstring).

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
    log = read_for_model(path, None, selection or Selection())
    if log.u is None:
        raise LogError(
            f"{path}: the log has no actuator signal (no /controller/u): a controller is "
            "realized from its input y and its output u",
            fix="actuator",
        )
    offset, source = operating_point(log, y_offset, estimate_offset, attachment=False)
    result = realize_controller(log.y, log.u, y_offset=offset, order=order)
    ctrl = Controller(
        result.Ac, result.Bc, result.Cc, result.Dc, None, result.y_offset, "identified"
    )
    name = f"controller realized from y and u of {Path(path).name}"
    model, plant_source = model_of(ctrl, name, log, plant_of, plant_model)
    return IoIdentification(str(path), log, result, source, model, plant_source)
