"""``confaudit check MODEL --attacker-model OTHER``: the verdict for an attacker with its own model.

The attacker options (``--sensors``, ``--actuators``, ``--estimate``) say which channels it
taps and what it computes, as for ``check`` alone (:mod:`confaudit.workflows.access`);
``OTHER`` is the model its estimator is built from. The verdict is
:func:`confaudit.maths.mismatch_access.judge_attacker_model`'s.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from confaudit.maths.access import AccessRequest
from confaudit.maths.mismatch_access import judge_attacker_model
from confaudit.maths.theory import TheoryOptions, TheoryResult, Verdict
from confaudit.model.file import open_model
from confaudit.model.records import Model


@dataclass(frozen=True, eq=False)
class AttackerCheck:
    """The verdict for the attacker with its own model (no stronger attackers: they would
    be the truth's, another question)."""

    model: Model
    model_file: Path | None
    attacker: Model
    attacker_file: Path | None
    result: TheoryResult
    stronger: None = None

    def leaks(self, against: str = "predictor") -> bool:
        """``--fail-on-leak``: this attacker leaks (``--against any`` adds nothing here)."""
        return self.result.verdict in (Verdict.LEAKS, Verdict.LEAKS_SLOWLY)

    def to_json(self) -> dict[str, Any]:
        return {
            "model": self.model.name,
            "model_file": None if self.model_file is None else str(self.model_file),
            "attacker_model_file": None if self.attacker_file is None else str(self.attacker_file),
            **self.result.to_json(),
        }


def check_attacker_model(
    model: Model | str | os.PathLike[str],
    attacker: Model | str | os.PathLike[str],
    request: AccessRequest | None = None,
    options: TheoryOptions | None = None,
) -> AttackerCheck:
    """Open both models and judge (see :func:`judge_attacker_model`)."""
    truth, t_path = (model, None) if isinstance(model, Model) else _open(model)
    other, o_path = (attacker, None) if isinstance(attacker, Model) else _open(attacker)
    access = (request or AccessRequest()).resolve(truth)
    result = judge_attacker_model(truth, other, access, options)
    return AttackerCheck(truth, t_path, other, o_path, result)


def _open(arg: str | os.PathLike[str]) -> tuple[Model, Path]:
    m, p = open_model(arg)
    return m, Path(p)
