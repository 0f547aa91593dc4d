"""A log audited with the attacker's own model: each estimator's true error beside the measured one.

For every estimator replayed from the attacker's model, the augmented recursion of
:mod:`confaudit.maths.mismatch` is run over the log's own sample pattern (its missing
samples are the attacker's prediction-only steps): the true covariance of the error per
sample. Its mean over the tail is what the measured ``final_error_rms`` estimates, its
diagonal the band of the plots (instead of the attacker's belief). No files here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from confaudit._validate import BoolArray, FloatArray, frozen
from confaudit.maths import mismatch as mm
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.estimators import registry
from confaudit.maths.estimators.registry import EstimatorName
from confaudit.maths.findings import tail_slice
from confaudit.maths.riccati import DEFAULT_PATIENCE, DEFAULT_RTOL
from confaudit.maths.theory import TheoryResult
from confaudit.model.records import Model


@dataclass(frozen=True, eq=False)
class ComputedErrors:
    """The true errors of one of the attacker's estimators on this log's sample grid.

    ``error_trace`` / ``actuator_trace``: ``tr Cov`` per sample (``N``), ``inf`` once the
    error has grown without bound; ``None`` where the quantity does not apply (an
    identified state basis has no ``xc`` error; no actuator map, no actuator error).
    """

    error_trace: FloatArray | None
    actuator_trace: FloatArray | None
    bounded: bool
    tail_fraction: float

    def _rms(self, trace: FloatArray | None) -> float | None:
        """Null for an unbounded error: the value at these samples is only how far it got."""
        if trace is None or not self.bounded:
            return None
        tail = trace[tail_slice(trace.shape[0], self.tail_fraction)]
        # a zero error comes out as +-rounding: clip before the square root
        value = float(np.sqrt(max(float(np.mean(tail)), 0.0))) if tail.size else None
        return value if value is not None and np.isfinite(value) else None

    def to_json(self) -> dict[str, Any]:
        return {
            "computed_final_error_rms": self._rms(self.error_trace),
            "computed_final_actuator_error_rms": self._rms(self.actuator_trace),
            "error_bounded": self.bounded,
        }


def true_errors(
    missing: Mapping[EstimatorName, BoolArray],
    truth: Model,
    th: TheoryResult,
    attacker: Model,
    acl: ClosedLoop | None,
    tail_fraction: float,
) -> dict[EstimatorName, tuple[ComputedErrors, FloatArray | None]]:
    """Per estimator (with its log's missing-sample flags): its true errors, and the true
    band ``sqrt(diag Cov(xc - xc^))`` per sample (``None`` for an identified basis)."""
    cl = th.closed
    if cl is None or cl.Sigma0 is None or truth.plant is None:
        return {}
    t = mm.truth_system(truth, cl)
    same_basis = attacker.controller.state_basis == "model"
    actuator = truth.controller.has_actuator_map and attacker.controller.has_actuator_map
    names: tuple[mm.ReadoutName, ...] = ()
    if same_basis:
        names += ("xc",)
    if actuator:
        names += ("actuator",)
    out: dict[EstimatorName, tuple[ComputedErrors, FloatArray | None]] = {}
    if not names:
        return out
    for name, miss in missing.items():
        pred = registry.attacker_estimator(name, attacker, acl)
        ro = mm.readouts(truth, cl, attacker, pred.n_x, names)
        seq = mm.sequence(
            t, pred, ro, mm.initial_covariance(cl, pred.n_x), miss,
            rtol=DEFAULT_RTOL, patience=DEFAULT_PATIENCE, store_diag=same_basis,
            stop_unstable=False,
        )  # fmt: skip
        N = miss.shape[0]
        cols = {n: seq.values[:N, k] for k, n in enumerate(ro.names)}
        computed = ComputedErrors(
            frozen(cols["xc"]) if "xc" in cols else None,
            frozen(cols["actuator"]) if "actuator" in cols else None,
            seq.bounded,
            tail_fraction,
        )
        band = None
        if seq.diag is not None:
            with np.errstate(invalid="ignore"):
                band = frozen(np.sqrt(np.clip(seq.diag[:N], 0.0, None)))
        out[name] = (computed, band)
    return out
