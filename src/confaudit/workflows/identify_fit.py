"""What an identification of a log is worth: the fit on a held-out part, what was missing.

Around :mod:`confaudit.maths.simfit`: the log is split at ``split`` (identified on
``[0, split)``, validated on ``[split, N)``; with no validation part, on the whole log,
in-sample), the identified controller is simulated free-running from ``y`` over the
validation part and its fit to ``u`` reported per channel, beside where ``u`` was missing,
the messages the reader dropped, and whether an estimated operating point lies within the
recorded values of ``y``. Warnings are sentences, the same in the text and in the JSON.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import IdentificationError
from confaudit.logs.read import LogData
from confaudit.maths.simfit import POOR_FIT, SimulationFit, outside_range, simulation_fit, true_runs

#: Default fraction of the log held out (its end) to validate the identified controller.
VALIDATION = 0.3
#: Runs of missing ``u`` listed (the count is always given).
LISTED_RUNS = 100


@dataclass(frozen=True, eq=False)
class FitCheck:
    """The validation of a controller identified from a log (module docstring)."""

    validation: float
    split: int
    samples: int
    fit: SimulationFit
    u_missing: tuple[tuple[int, int], ...]
    dropped: dict[str, int]
    y_range: tuple[tuple[float, float], ...]
    offset_outside: tuple[int, ...]
    y_offset: tuple[float, ...]

    @property
    def in_sample(self) -> bool:
        return self.split >= self.samples

    def warnings(self) -> list[str]:
        """The warnings, one sentence each."""
        out = []
        part = "the whole log (in-sample)" if self.in_sample else "the validation part"
        f = self.fit
        if f.compared == 0:
            out.append(
                f"nothing to validate: no sample of {part} has both u and a simulated u "
                "(too short, or y or u missing)"
            )
        for j, v in enumerate(f.fit):
            if np.isnan(v) and f.compared:
                out.append(
                    f"no fit for u[{j}]: it is constant on {part}, which therefore cannot "
                    "judge the controller there"
                )
            elif v == -np.inf:
                out.append(f"poor fit: the free-run simulation of u[{j}] from y diverged on {part}")
            elif v < POOR_FIT:
                out.append(
                    f"poor fit: the free-run simulation of u from y fits u[{j}] to {v:.1f} % "
                    f"on {part} (below {POOR_FIT:g} %): the identified controller does not "
                    "reproduce this log, and audits with it are not sound"
                )
        for j in self.offset_outside:
            lo, hi = self.y_range[j]
            out.append(
                f"the estimated operating point y_offset[{j}] = {self.y_offset[j]:.6g} lies "
                f"outside every recorded value of y[{j}] ([{lo:.6g}, {hi:.6g}]): the data do "
                "not support it; give the operating point with --y-offset"
            )
        return out

    def lines(self) -> list[str]:
        """The summary lines of the text output (warnings excluded)."""
        f = self.fit
        fits = ", ".join("n/a" if np.isnan(v) else f"{v:.1f} %" for v in f.fit)
        if self.in_sample:
            where = f"over the whole log (in-sample), samples [0, {self.samples})"
        else:
            where = (
                f"on the last {self.validation:.0%} (samples [{self.split}, {self.samples})), "
                f"identified on samples [0, {self.split})"
            )
        lines = [
            f"simulation fit of u from y: {fits} {where}",
            f"  free run from a least-squares initial state on the first {f.initial_samples} "
            f"samples; {f.compared} samples compared in {f.stretches} stretch(es) of finite y",
        ]
        missing = sum(b - a for a, b in self.u_missing)
        if missing:
            runs = ", ".join(f"[{a}, {b})" for a, b in self.u_missing[:5])
            more = f" and {len(self.u_missing) - 5} more" if len(self.u_missing) > 5 else ""
            lines.append(
                f"u missing at {missing} samples in {len(self.u_missing)} run(s): {runs}{more}"
            )
        else:
            lines.append("u missing at no sample")
        d = self.dropped
        lines.append(
            f"messages dropped by the reader: {d['total']} ({d['duplicate']} duplicate, "
            f"{d['outside_grid']} outside the grid, {d['undecodable']} undecodable)"
        )
        return lines

    def to_json(self) -> dict[str, Any]:
        f = self.fit

        def value(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "validation": self.validation,
            "fit_samples": [0, self.split],
            "validation_samples": [0 if self.in_sample else self.split, self.samples],
            "simulation_fit": [value(v) for v in f.fit],
            "simulation_fit_in_sample": self.in_sample,
            "simulation_diverged": bool(np.any(f.fit == -np.inf)),
            "simulation_compared_samples": f.compared,
            "simulation_stretches": f.stretches,
            "simulation_initial_samples": f.initial_samples,
            "poor_fit": f.poor(),
            "poor_fit_threshold": POOR_FIT,
            "u_missing_samples": sum(b - a for a, b in self.u_missing),
            "u_missing_runs": len(self.u_missing),
            "u_missing_ranges": [list(r) for r in self.u_missing[:LISTED_RUNS]],
            "dropped_messages": dict(self.dropped),
            "y_range": [list(r) for r in self.y_range],
            "y_offset_outside_data": list(self.offset_outside),
            "warnings": self.warnings(),
        }


def split_point(samples: int, validation: float) -> int:
    """The first sample of the validation part (``samples`` when there is none)."""
    if not 0.0 <= validation < 1.0:
        raise IdentificationError(
            f"must be at least 0 and below 1, got {validation!r}", parameter="validation"
        )
    return samples - round(validation * samples)


def check_fit(
    log: LogData,
    u: FloatArray,
    controller: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
    *,
    validation: float,
    split: int,
    offset_estimated: bool,
) -> FitCheck:
    """Validate ``controller = (Ac, Bc, Cc, Dc, y_offset)`` identified on ``[0, split)`` of
    ``log`` (module docstring)."""
    A, B, C, D, y0 = controller
    y = log.y
    n = int(y.shape[0])
    start = 0 if split >= n else split
    fit = simulation_fit(A, B, C, D, y0, y, u, start, n)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(y)
        lo = np.where(finite, y, np.inf).min(axis=0)
        hi = np.where(finite, y, -np.inf).max(axis=0)
    y_range = tuple((float(a), float(b)) for a, b in zip(lo, hi, strict=True))
    outside = tuple(outside_range(y0, y)) if offset_estimated else ()
    return FitCheck(
        validation=validation,
        split=split,
        samples=n,
        fit=fit,
        u_missing=tuple(true_runs(~np.all(np.isfinite(u), axis=1))),
        dropped=log.damage.dropped_json(),
        y_range=y_range,
        offset_outside=outside,
        y_offset=tuple(float(v) for v in y0),
    )
