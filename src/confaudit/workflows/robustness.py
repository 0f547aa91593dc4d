"""``confaudit robustness``: the studies of :mod:`confaudit.maths.robustness` and
:mod:`confaudit.maths.listening` for one or more models, timed, as one JSON document.

No mathematics here: the studies are run, timed and put into the shape of docs/json.md
(``robustness --json``); infinite errors become ``null`` (JSON has no infinity).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit import limits
from confaudit._validate import FloatArray
from confaudit.maths import listening, robustness
from confaudit.maths.robustness import Perturb, Sweep
from confaudit.maths.theory import TheoryOptions
from confaudit.model.records import Model

DEFINITION = (
    "each perturbed matrix M is replaced by M (1 + eps Delta) entrywise (zeros stay zeros), "
    "Delta independent standard normals; draw j uses the same Delta at every level, from "
    "numpy.random.default_rng([seed, j]) in the order plant A, B, C, controller A, B, C, D"
)


@dataclass(frozen=True, eq=False)
class ModelStudy:
    """One model's studies and how long they took."""

    model: Model
    source: str
    sweep: Sweep
    listening: listening.ListeningStudy | None
    seconds: float

    def to_json(self) -> dict[str, Any]:
        s = self.sweep
        est: dict[str, Any] = {}
        for name in s.ratios:
            est[name] = {
                "median": _list(s.median(name)),
                "q90": _list(s.quantile(name)),
                "no_stationary": s.unbounded(name),
                "tolerance": s.tolerance(name),
                "exact": _num(s.exact[name]),
            }
        doc: dict[str, Any] = {
            "model": self.model.name,
            "model_file": self.source,
            "seconds": round(self.seconds, 3),
            "estimators": est,
            "identify": None,
        }
        lst = self.listening
        if lst is not None:
            order = robustness.order_statistic(lst.orders, 0.5)
            doc["identify"] = {
                "samples": list(lst.samples),
                "draws": lst.draws,
                "fresh_samples": lst.fresh,
                "refused": [int(n) for n in np.count_nonzero(lst.orders == 0, axis=1)],
                "order_median": [int(v) for v in order],
                "estimators": {
                    name: {
                        "median": _list(robustness.order_statistic(v, 0.5)),
                        "q90": _list(robustness.order_statistic(v, robustness.QUANTILE)),
                        "exact_median": _num(
                            float(robustness.order_statistic(lst.exact[name], 0.5)[0])
                        ),
                    }
                    for name, v in lst.ratios.items()
                },
            }
        return doc


@dataclass(frozen=True, eq=False)
class RobustnessStudy:
    """Every model's study under one set of options."""

    perturb: Perturb
    levels: tuple[float, ...]
    draws: int
    seed: int
    identify: tuple[int, ...] | None
    models: tuple[ModelStudy, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "perturb": self.perturb,
            "levels": sorted(self.levels),
            "draws": self.draws,
            "seed": self.seed,
            "leak_fraction": robustness.LEAK_FRACTION,
            "quantile": robustness.QUANTILE,
            "definition": DEFINITION,
            "identify_samples": None if self.identify is None else sorted(self.identify),
            "models": [m.to_json() for m in self.models],
        }


def run_robustness(
    models: list[tuple[Model, str]],
    *,
    perturb: Perturb = "all",
    levels: tuple[float, ...] = robustness.LEVELS,
    draws: int = robustness.DRAWS,
    seed: int = 0,
    identify: tuple[int, ...] | None = None,
    options: TheoryOptions | None = None,
) -> RobustnessStudy:
    """Run the studies for each ``(model, source)`` (see the module docstring)."""
    limits.check_draws(draws)
    if identify is not None:
        limits.check_identify_samples(identify)
    out = []
    for model, source in models:
        t0 = time.perf_counter()
        sw = robustness.sweep(model, perturb, levels, draws, seed, options)
        lst = None if identify is None else listening.study(model, identify, draws, seed)
        out.append(ModelStudy(model, source, sw, lst, time.perf_counter() - t0))
    return RobustnessStudy(perturb, levels, draws, seed, identify, tuple(out))


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _list(a: FloatArray) -> list[float | None]:
    return [_num(float(v)) for v in a]
