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
from typing import Any, Literal

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, LogError, ModelError
from confaudit.logs.read import LogData
from confaudit.maths.realization import Realization, realize_controller
from confaudit.model.file import dumps_model, open_model
from confaudit.model.records import Controller, Model
from confaudit.workflows.audit_file import Selection, read_streaming
from confaudit.workflows.identify_fit import VALIDATION, FitCheck, check_fit, split_point

IoOffsetSource = Literal["given", "log metadata", "estimated"]

_TEXT: dict[IoOffsetSource, str] = {
    "given": "given",
    "log metadata": "from the log's metadata",
    "estimated": "estimated with the matrices",
}


@dataclass(frozen=True, eq=False)
class IoIdentification:
    """A realization found from a log's ``y`` and ``u``, and the model it gives."""

    log_path: str
    log: LogData
    result: Realization
    offset_source: IoOffsetSource
    model: Model
    plant_source: str | None
    check: FitCheck

    def header(self) -> str:
        """The comment block at the top of the written model file."""
        r, log = self.result, self.log
        sv = ", ".join(f"{v:.3g}" for v in r.singular_values[: r.order + 2])
        lines = [
            f"Realized by confaudit identify --from-io from {Path(self.log_path).name} "
            f"({log.samples} samples, Ts = {log.sample_time!r} s from {log.sample_time_source}).",
            f"Deterministic MOESP, {r.block_rows} block rows, {r.windows} windows; order "
            f"{r.order} ({'given' if r.order_given else 'at the largest singular-value gap'}; "
            f"singular values {sv}).",
            f"Relative residual {r.residual:.3g}; rho(Ac) = {r.controller_spectral_radius!r}.",
            "The state basis is the realization's, not the true controller's: compare u, "
            "never xc entrywise.",
            f"y_offset: {_TEXT[self.offset_source]}.",
            *self.check.lines()[:1],
            *(f"WARNING: {w}" for w in self.check.warnings()),
        ]
        if self.plant_source is not None:
            lines.append(f"Plant from {self.plant_source}.")
        return "\n".join(lines)

    def text(self) -> str:
        return dumps_model(self.model, self.header())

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
    if y_offset is not None and estimate_offset:
        raise IdentificationError(
            "an offset was given and its estimate asked for: choose one", parameter="y_offset"
        )
    plant_of: Model | None = None
    if plant_model is not None:
        plant_of, plant_path = open_model(plant_model)
        if plant_of.plant is None:
            raise ModelError(
                f"{plant_path}: merging needs a model file with a [plant] table", parameter="plant"
            )
    log = read_streaming(path, selection or Selection())
    if log.u is None:
        raise LogError(
            f"{path}: the log has no actuator signal (no /controller/u): a controller is "
            "realized from its input y and its output u",
            fix="actuator",
        )
    n_y = int(log.y.shape[1])
    offset, source = _offset(log, y_offset, estimate_offset, n_y)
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
    if plant_of is None:
        return IoIdentification(
            str(path), log, result, source, Model(log.sample_time, ctrl, None, name), None, check
        )
    ts = plant_of.sample_time
    if abs(ts - log.sample_time) > 1e-9 * ts:
        raise ModelError(
            f"the plant model's sample_time {ts!r} differs from the log's {log.sample_time!r}",
            parameter="plant",
        )
    title = f"{plant_of.name or Path(plant_model or '').name}, with the {name}"
    merged = Model(ts, ctrl, plant_of.plant, title)
    return IoIdentification(str(path), log, result, source, merged, str(plant_model), check)


def _offset(
    log: LogData, given: tuple[float, ...] | None, estimate: bool, n_y: int
) -> tuple[FloatArray | None, IoOffsetSource]:
    if estimate:
        return None, "estimated"
    if given is not None:
        values = list(given) * n_y if len(given) == 1 else list(given)
        if len(values) != n_y:
            raise IdentificationError(
                f"{len(given)} values for {n_y} channels of y", parameter="y_offset"
            )
        return np.array(values, dtype=np.float64), "given"
    if log.y_offset is not None:
        return np.array(log.y_offset), "log metadata"
    return None, "estimated"
