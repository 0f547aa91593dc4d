"""The demo's last stage: how much model knowledge the bundled models' leaks need.

Runs ``confaudit robustness`` on K_S, K_U and K_I (:mod:`confaudit.workflows.robustness`)
with the demo's draws and identification lengths and writes::

    OUT/robustness/robustness.{json,md,html}  (+ the Markdown report's PNGs)
    OUT/figures/robustness.png                the error against eps and against N
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from confaudit import _atomic
from confaudit.maths.estimators.registry import BUNDLED, KALMAN
from confaudit.model.records import Model
from confaudit.outputs.robustness import write_robustness_report
from confaudit.outputs.robustness_plots import plot_overview
from confaudit.workflows.demo.config import DemoConfig
from confaudit.workflows.robustness import run_robustness

STAGE = "robustness: perturbed and identified attackers"


@dataclass(frozen=True)
class RobustnessPart:
    """What the stage wrote, and its JSON document (for the front page)."""

    doc: dict[str, Any]
    json: Path
    report: Path
    report_html: Path
    figure: Path


def robustness_stage(
    models: dict[str, Model], out: Path, cfg: DemoConfig, say: Callable[[str, int, int], None]
) -> RobustnessPart:
    """Run the study for ``models`` (keyed ``KS``, ``KU``, ``KI``) and write its outputs."""
    folder = out / "robustness"
    folder.mkdir(parents=True, exist_ok=True)
    keys = ("KS", "KU", "KI")
    say(STAGE, 0, len(keys))
    studies = []
    for i, k in enumerate(keys):
        studies.append(
            run_robustness(
                [(models[k], f"three-tank-{k}.toml")],
                draws=cfg.robustness_draws,
                seed=cfg.seed,
                identify=cfg.identify_samples,
            )
        )
        say(STAGE, i + 1, len(keys))
    doc = studies[0].to_json()
    doc["models"] = [m for s in studies for m in s.to_json()["models"]]
    path = folder / "robustness.json"
    _atomic.write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    write_robustness_report(doc, folder / "robustness.md")
    write_robustness_report(doc, folder / "robustness.html")
    figure = out / "figures" / "robustness.png"
    _atomic.write_bytes(figure, plot_overview(doc))
    return RobustnessPart(doc, path, folder / "robustness.md", folder / "robustness.html", figure)


#: The identified attacker does "as well as the exact model" within this factor (and 1e-20).
AS_WELL = 2.0


def tolerance_rows(doc: dict[str, Any]) -> list[tuple[str, ...]]:
    """``(model, kalman, observer, replica, identified from)``: eps* per estimator and the
    fewest samples N from which the identified controller's kalman does as well as the
    exact model's (median within a factor :data:`AS_WELL`, no identification refused)."""
    rows: list[tuple[str, ...]] = []
    for m in doc["models"]:
        tol = [m["estimators"][n]["tolerance"] for n in BUNDLED]
        rows.append(
            (str(m["model"]), *("none" if t is None else f"{t:g}" for t in tol), _enough(m))
        )
    return rows


def _enough(m: dict[str, Any]) -> str:
    ident = m["identify"]
    if ident is None:
        return "—"
    k = ident["estimators"][KALMAN]
    exact = k["exact_median"]
    for n, refused, med in zip(ident["samples"], ident["refused"], k["median"], strict=True):
        if refused or med is None or exact is None:
            continue
        if med <= AS_WELL * exact + 1e-20:
            return f"{n} samples"
    return f"more than {ident['samples'][-1]} samples"
