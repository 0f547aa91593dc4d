"""``confaudit exposure``: a model file in, every tap set judged, JSON and report out."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from confaudit import _atomic
from confaudit._files import check_distinct, check_not_inputs
from confaudit.maths.access import DEFAULT_LAG, Estimate
from confaudit.maths.exposure import Exposure, exposure, resolve_search
from confaudit.maths.theory import TheoryOptions
from confaudit.model.channels import channel_names
from confaudit.model.file import open_model, resolve_model_path
from confaudit.model.records import Model


@dataclass(frozen=True, eq=False)
class ExposureRun:
    """One model's exposure to each kind of attacker asked for (the first one leads)."""

    model: Model
    model_file: Path
    exposures: tuple[Exposure, ...]
    elapsed_s: float

    @property
    def title(self) -> str:
        return self.model.name or self.model_file.name

    def to_json(self) -> dict[str, Any]:
        """The first attacker's keys at the top level; ``attackers`` holds every one."""
        docs = [e.to_json() for e in self.exposures]
        return {**docs[0], "model_file": str(self.model_file), "attackers": docs}


def run_exposure(
    model: str | os.PathLike[str],
    estimates: Sequence[Estimate] = (Estimate.PREDICTOR,),
    lag: int = DEFAULT_LAG,
    options: TheoryOptions | None = None,
    *,
    workers: int | None = None,
    search: str = "auto",
) -> ExposureRun:
    """Load ``model`` (a file or a bundled name) and find its minimal leaking and protect
    sets for each estimate, by ``search`` (:func:`confaudit.maths.exposure.exposure`).

    Raises
    ------
    ModelError
        A malformed model, or more channels than the search takes.
    """
    start = time.perf_counter()
    m, path = open_model(model)
    resolve_search(m, search)  # refused before the channel names and the work
    sensors, actuators = channel_names(m)
    done = tuple(
        exposure(
            m,
            est,
            lag,
            options,
            workers=workers,
            sensor_names=sensors,
            actuator_names=actuators,
            search=search,
        )
        for est in dict.fromkeys(estimates)
    )
    return ExposureRun(m, Path(path), done, time.perf_counter() - start)


def check_outputs(
    json_path: Path | None,
    report: Path | None,
    *,
    force: bool = True,
    model: str | os.PathLike[str] | None = None,
) -> None:
    """Fail before the work: an unknown report format, an unwritable directory, an output
    that is the model file or another output (a report's figures included), whatever
    ``force`` says, or, without ``force``, one that exists."""
    if report is not None:
        from confaudit.outputs.report.document import report_format

        report_format(report)
    named = [(k, p) for k, p in (("json", json_path), ("report", report)) if p is not None]
    if model is not None:
        check_not_inputs(named, [resolve_model_path(model)])
    check_distinct(named)
    for _, p in named:
        _atomic.check_writable(p, force=force)


def write_exposure_outputs(
    run: ExposureRun, json_path: Path | None, report: Path | None
) -> list[Path]:
    """Write the JSON and the report; every file written (the report's PNGs included)."""
    written: list[Path] = []
    if json_path is not None:
        _atomic.write_text(json_path, json.dumps(run.to_json(), indent=2) + "\n")
        written.append(json_path)
    if report is not None:
        from confaudit.outputs.exposure_report import write_exposure_report

        written += write_exposure_report(run.exposures, report, run.title)
    return written
