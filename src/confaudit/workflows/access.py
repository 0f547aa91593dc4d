"""``confaudit check`` for the attacker a user asks for.

The options ``--sensors``, ``--actuators`` (0-based rows, ``all``, ``none`` or the model's
channel names), ``--estimate`` and ``--lag`` make an
:class:`~confaudit.maths.access.AccessRequest`; :func:`check_model` judges it and the
attackers one step stronger.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from confaudit.maths.access import Access, AccessRequest
from confaudit.maths.reference import SetpointVerdicts, judge_setpoint
from confaudit.maths.stronger import StrongerAttackers, judge_with_stronger
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.file import open_model
from confaudit.model.records import Model

LEAKING = (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)


@dataclass(frozen=True, eq=False)
class CheckResult:
    """``confaudit check``: the verdict for the attacker asked for, and stronger ones."""

    model: Model
    model_file: Path | None
    access: Access
    result: TheoryResult
    stronger: StrongerAttackers
    #: With a ``[reference]``: the attacker that knows the setpoint and the one that does not.
    setpoint: SetpointVerdicts | None = None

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
            **({} if self.setpoint is None else {"reference": self.setpoint.to_json()}),
        }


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
    setpoint = None
    if m.reference is not None:
        setpoint = judge_setpoint(
            m, result, options, paper_attacker=access.is_paper(m.controller.n_y)
        )
    return CheckResult(m, path, access, result, stronger, setpoint)


__all__ = ["AccessRequest", "CheckResult", "check_model"]
