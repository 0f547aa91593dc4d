"""Which attacker a user asks for, and ``confaudit check`` for it (issue 12).

The options ``--sensors``, ``--actuators`` (0-based rows, ``all``, ``none`` or the model's
channel names), ``--estimate`` and ``--lag`` become an :class:`Access` for one model;
:func:`check_model` judges it and the attackers one step stronger.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from confaudit.errors import ModelError
from confaudit.maths.access import DEFAULT_LAG, Access, Estimate
from confaudit.maths.attackers import Attackers
from confaudit.maths.stronger import StrongerAttackers, stronger_attackers
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.channels import channel_names, resolve_channels
from confaudit.model.file import open_model
from confaudit.model.records import Model

LEAKING = (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)


@dataclass(frozen=True)
class AccessRequest:
    """An attacker as the user writes it (strings or index lists; ``None``: default)."""

    sensors: str | tuple[int, ...] | None = None
    actuators: str | tuple[int, ...] | None = None
    estimate: Estimate | str = Estimate.PREDICTOR
    lag: int = DEFAULT_LAG

    def resolve(self, model: Model) -> Access:
        """The :class:`Access` this names in ``model``.

        Raises
        ------
        ModelError
            An unknown channel, a row out of range, actuator rows without an actuator map.
        """
        names_y, names_u = channel_names(model)
        c = model.controller
        sensors = resolve_channels(
            self.sensors, c.n_y, names_y, parameter="sensors", default_all=True
        )
        wanted = self.actuators
        if (
            c.n_u is None
            and wanted is not None
            and str(wanted).strip().lower() not in ("none", "", "()")
        ):
            raise ModelError(
                "the model has no actuator map (controller.C, controller.D) to tap",
                parameter="actuators",
            )
        actuators = resolve_channels(
            wanted, c.n_u or 0, names_u, parameter="actuators", default_all=False
        )
        access = Access(sensors, actuators, Estimate(self.estimate), self.lag)
        access.check(model)
        return access


@dataclass(frozen=True, eq=False)
class CheckResult:
    """``confaudit check``: the verdict for the attacker asked for, and stronger ones."""

    model: Model
    model_file: Path | None
    access: Access
    result: TheoryResult
    stronger: StrongerAttackers

    def leaks(self, against: str = "predictor") -> bool:
        """``--fail-on-leak``: the attacker judged leaks (``predictor``), or it or any
        stronger attacker does (``any``)."""
        if self.result.verdict in LEAKING:
            return True
        return against == "any" and self.stronger.any_leaks

    def to_json(self) -> dict[str, Any]:
        return {
            "model": self.model.name,
            "model_file": None if self.model_file is None else str(self.model_file),
            **self.result.to_json(),
        }


def judge_with_stronger(
    model: Model, access: Access, options: TheoryOptions | None = None
) -> tuple[TheoryResult, StrongerAttackers]:
    """The verdict for ``access`` (with its cross-check) and the stronger attackers'."""
    judge = Attackers(model, options or TheoryOptions())
    result = judge.judge(access)
    names_y, names_u = channel_names(model)
    stronger = stronger_attackers(
        judge, result, access, sensor_names=names_y, actuator_names=names_u
    )
    return replace(result, stronger_attackers=stronger), stronger


def check_model(
    model: Model | str | os.PathLike[str],
    request: AccessRequest | None = None,
    options: TheoryOptions | None = None,
) -> CheckResult:
    """Judge the attacker ``request`` names (default: the paper's) on ``model``."""
    if isinstance(model, Model):
        m, path = model, None
    else:
        m, p = open_model(model)
        path = Path(p)
    access = (request or AccessRequest()).resolve(m)
    result, stronger = judge_with_stronger(m, access, options)
    return CheckResult(m, path, access, result, stronger)
