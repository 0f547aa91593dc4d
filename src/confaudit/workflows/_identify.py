"""What ``confaudit identify`` does around either fit of the controller.

:mod:`.identify_log` fits ``Ac, Bc (, Cc, Dc)`` to a logged controller state
(:func:`confaudit.maths.identify.identify_controller`); :mod:`.identify_io` realizes a
controller from ``y`` and ``u`` alone (:func:`confaudit.maths.realization.realize_controller`).
Both check their options, open the plant model to merge with before reading the log,
decide the operating point in the same order and build the written model the same way:
those steps are here, once. No numerics.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Generic, Literal, TypeVar, overload

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError, ModelError
from confaudit.logs.read import LogData
from confaudit.model.file import dumps_model, loads_model, open_model
from confaudit.model.records import Controller, Model

#: Where the operating point ``y_offset`` came from.
OffsetSource = Literal["given", "estimated", "log metadata", "model.toml attachment", "none"]
#: ... when realized from ``y`` and ``u``: the attacker has no attachment, and an unknown
#: offset is estimated with the matrices.
IoOffsetSource = Literal["given", "log metadata", "estimated"]

OFFSET_TEXT: dict[str, str] = {
    "given": "given",
    "estimated": "estimated with the matrices",
    "log metadata": "from the log's metadata",
    "model.toml attachment": "from the log's model.toml attachment",
    "none": "none known, zero used",
}


def plant_to_merge(
    y_offset: tuple[float, ...] | None,
    estimate_offset: bool,
    plant_model: str | os.PathLike[str] | None,
) -> Model | None:
    """Check the offset options and open ``plant_model`` (``None``: controller only).

    Raises
    ------
    IdentificationError
        An offset was given and its estimate asked for.
    ModelError
        ``plant_model`` is unusable or has no ``[plant]``.
    """
    if y_offset is not None and estimate_offset:
        raise IdentificationError(
            "an offset was given and its estimate asked for: choose one", parameter="y_offset"
        )
    if plant_model is None:
        return None
    plant_of, plant_path = open_model(plant_model)
    if plant_of.plant is None:
        raise ModelError(
            f"{plant_path}: merging needs a model file with a [plant] table", parameter="plant"
        )
    return plant_of


@overload
def operating_point(
    log: LogData,
    given: tuple[float, ...] | None,
    estimate: bool,
    *,
    attachment: Literal[True],
) -> tuple[FloatArray | None, OffsetSource]: ...


@overload
def operating_point(
    log: LogData,
    given: tuple[float, ...] | None,
    estimate: bool,
    *,
    attachment: Literal[False],
) -> tuple[FloatArray | None, IoOffsetSource]: ...


def operating_point(
    log: LogData, given: tuple[float, ...] | None, estimate: bool, *, attachment: bool
) -> tuple[FloatArray | None, OffsetSource]:
    """The ``y_offset`` to fit with (``None``: estimated with the matrices) and its source.

    In this order: estimated if asked; given (one value for every channel, or one per
    channel); the log's metadata; then, with ``attachment``, the log's ``model.toml``
    attachment, else zero ("none"); without, estimated.

    Raises
    ------
    IdentificationError
        ``given`` has neither one value nor one per channel of ``y``.
    """
    n_y = int(log.y.shape[1])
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
    if not attachment:
        return None, "estimated"
    if log.model_toml is not None:
        try:
            attached = loads_model(log.model_toml).controller.y_offset
        except ModelError:
            attached = None
        if attached is not None:
            return np.array(attached), "model.toml attachment"
    return np.zeros(n_y), "none"


def model_of(
    ctrl: Controller,
    name: str,
    log: LogData,
    plant_of: Model | None,
    plant_model: str | os.PathLike[str] | None,
) -> tuple[Model, str | None]:
    """The model to write: ``ctrl`` alone (``sample_time`` from the log), or merged with
    the plant of ``plant_of`` (read from ``plant_model``); and the plant's source.

    Raises
    ------
    ModelError
        The plant model's ``sample_time`` differs from the log's.
    """
    if plant_of is None:
        return Model(log.sample_time, ctrl, None, name), None
    ts = plant_of.sample_time
    if abs(ts - log.sample_time) > 1e-9 * ts:
        raise ModelError(
            f"the plant model's sample_time {ts!r} differs from the log's {log.sample_time!r}",
            parameter="plant",
        )
    title = f"{plant_of.name or Path(plant_model or '').name}, with the {name}"
    return Model(ts, ctrl, plant_of.plant, title), str(plant_model)


R = TypeVar("R")
S = TypeVar("S", bound=str)


@dataclass(frozen=True, eq=False)
class Identified(ABC, Generic[R, S]):
    """A controller found in a log (``result``, the fit's), the model it gives, where the
    operating point and the plant came from; :meth:`text` is the model file to write."""

    log_path: str
    log: LogData
    result: R
    offset_source: S
    model: Model
    plant_source: str | None

    #: The header's first words: how the model was made.
    made_by: ClassVar[str]

    @abstractmethod
    def fit_lines(self) -> list[str]:
        """The header's lines on the fit (method, residuals, ``rho(Ac)``)."""

    def check_lines(self) -> list[str]:
        """The header's lines on how well the model reproduces the log (none by default)."""
        return []

    def header(self) -> str:
        """The comment block at the top of the written model file: how it was made from
        which log, the fit, where ``y_offset`` and the plant came from."""
        log = self.log
        lines = [
            f"{self.made_by} from {Path(self.log_path).name} "
            f"({log.samples} samples, Ts = {log.sample_time!r} s from {log.sample_time_source}).",
            *self.fit_lines(),
            f"y_offset: {OFFSET_TEXT[self.offset_source]}.",
            *self.check_lines(),
        ]
        if self.plant_source is not None:
            lines.append(f"Plant from {self.plant_source}.")
        return "\n".join(lines)

    def text(self) -> str:
        """The model file: header comment, then the canonical model."""
        return dumps_model(self.model, self.header())
