"""The actuator limits of a model file's optional ``[actuator_limits]`` table.

A real controller's output is clipped to what the actuator can do; where it is, the loop
is not the model's ``u = Cc xc + Dc y`` (:mod:`confaudit.maths.segments` marks those
samples). ``lower`` and ``upper`` hold one entry per actuator channel; either may be left
out, and ``nan`` in an entry means no limit on that side of that channel (TOML writes it
``nan``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import ModelError

KEYS = ("lower", "upper")


@dataclass(frozen=True, eq=False)
class ActuatorLimits:
    """``lower`` and ``upper`` bounds of ``u``, ``(n_u,)`` each (NaN: no bound)."""

    lower: FloatArray
    upper: FloatArray

    @property
    def n_u(self) -> int:
        return int(self.lower.shape[0])

    def to_toml_lines(self) -> list[str]:
        """The ``[actuator_limits]`` table as model-file lines (floats by ``repr``)."""

        def entries(v: FloatArray) -> str:
            return ", ".join("nan" if np.isnan(x) else repr(float(x)) for x in v)

        return [
            "[actuator_limits]",
            f"lower = [{entries(self.lower)}]",
            f"upper = [{entries(self.upper)}]",
        ]


def parse_actuator_limits(table: Any, n_u: int | None) -> ActuatorLimits:
    """Validate the ``[actuator_limits]`` table (``n_u``: the controller's outputs, when
    known).

    Raises
    ------
    ModelError
        Unknown keys, entries that are not numbers, lengths that differ from each other or
        from ``n_u``, or a lower bound not below its upper bound.
    """
    if not isinstance(table, Mapping):
        raise ModelError("actuator_limits: must be a table ([actuator_limits])")
    for key in table:
        if key not in KEYS:
            raise ModelError(f"actuator_limits.{key}: unknown key (have lower, upper)")
    if not table:
        raise ModelError("actuator_limits: give lower, upper or both")
    given = {k: _vector(table[k], f"actuator_limits.{k}") for k in KEYS if k in table}
    n = n_u if n_u is not None else len(next(iter(given.values())))
    for key, v in given.items():
        if v.shape[0] != n:
            raise ModelError(f"actuator_limits.{key}: has {v.shape[0]} entries, u has {n}")
    lower = given.get("lower", np.full(n, np.nan))
    upper = given.get("upper", np.full(n, np.nan))
    both = ~np.isnan(lower) & ~np.isnan(upper)
    if np.any(lower[both] >= upper[both]):
        raise ModelError("actuator_limits.lower: must be below actuator_limits.upper")
    for v in (lower, upper):
        v.setflags(write=False)
    return ActuatorLimits(lower, upper)


def _vector(value: Any, key: str) -> FloatArray:
    if not isinstance(value, list) or not value:
        raise ModelError(f"{key}: must be a non-empty list of numbers")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        raise ModelError(f"{key}: must be a list of numbers")
    arr = np.array(value, dtype=np.float64)
    if np.any(np.isinf(arr)):
        raise ModelError(f"{key}: entries must be finite (nan: no limit)")
    return arr
