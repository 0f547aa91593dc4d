"""What a log shows, beside what the theory predicts (issue 4, "Findings").

Pure functions on arrays: error statistics of an estimate against the logged
controller state, the error seen through the actuator channel, and the consistency
test of model against log.

Consistency (normalised innovation squared): for the attacker's Kalman filter on a
model that fits the data, the innovations ``r(k) = y(k) - Cz z^(k)`` are independent
``N(0, Cz Sz(k) Cz^T + R)``, so ``NIS(k) = r^T (Cz Sz Cz^T + R)^-1 r ~ chi2(n_y)`` and
the sum over ``N`` samples is ``chi2(N n_y)``. The model matches the log when that sum
lies inside the two-sided ``1 - alpha`` interval. Without a plant model there is no
innovation; then the controller equation ``xc(k+1) = Ac xc(k) + Bc (y(k) - y0)`` itself
is checked on the logged ``xc`` (its relative residual must be at rounding level).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.special

from confaudit._validate import FloatArray
from confaudit.model.records import Controller

#: Fraction of the samples (the last ones) over which final errors are averaged.
TAIL_FRACTION = 0.1
#: Significance level of the consistency test.
ALPHA = 1e-3
#: Largest relative residual of the controller equation that counts as a match.
CONTROLLER_RESIDUAL_TOL = 1e-6


@dataclass(frozen=True)
class ErrorSummary:
    """``final_error_rms = sqrt(mean ||xc - xc^||^2)`` over the last 10 % of samples
    (those with a logged ``xc``) and that divided by ``sqrt(mean ||xc||^2)`` there."""

    final_error_rms: float | None
    relative_final_error: float | None
    tail_samples: int


@dataclass(frozen=True)
class Consistency:
    """Outcome of the model-versus-log test (see module docstring)."""

    method: Literal["nis-chi2", "controller-equation", "none"]
    passed: bool | None
    statistic: float | None
    dof: int | None
    p_value: float | None
    mean_nis: float | None
    samples: int

    def to_json(self) -> dict[str, object]:
        return {
            "method": self.method,
            "statistic": self.statistic,
            "dof": self.dof,
            "p_value": self.p_value,
            "mean_nis": self.mean_nis,
            "samples": self.samples,
            "alpha": ALPHA if self.method == "nis-chi2" else None,
        }


def rows_times(X: FloatArray, M: FloatArray) -> FloatArray:
    """``X @ M.T`` for a tall ``X``: einsum, since numpy's matmul is ~8x slower on
    million-row arrays with a handful of columns."""
    return np.asarray(np.einsum("kj,ij->ki", X, M), dtype=float)


def tail_slice(n: int, fraction: float = TAIL_FRACTION) -> slice:
    """The last ``ceil(fraction * n)`` samples (at least one)."""
    return slice(n - max(1, int(np.ceil(fraction * n))), n)


def error_summary(
    error: FloatArray, reference: FloatArray, fraction: float = TAIL_FRACTION
) -> ErrorSummary:
    """Summarise ``error = xc - xc^`` (rows NaN where unknown) against ``reference = xc``."""
    tail = tail_slice(error.shape[0], fraction)
    e, x = error[tail], reference[tail]
    # NaN means unknown (a gap); an infinite error (a diverged estimate) counts, as infinity
    ok = ~np.any(np.isnan(e), axis=1) & np.all(np.isfinite(x), axis=1)
    if not np.any(ok):
        return ErrorSummary(None, None, 0)
    with np.errstate(over="ignore", invalid="ignore"):
        rms = float(np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1))))
    ref = float(np.sqrt(np.mean(np.sum(x[ok] ** 2, axis=1))))
    return ErrorSummary(rms, rms / ref if ref > 0 else None, int(np.count_nonzero(ok)))


def nis_consistency(
    nis: FloatArray, dof_per_sample: int | FloatArray, alpha: float = ALPHA
) -> Consistency:
    """Two-sided chi-square test of the summed NIS (NaN entries, i.e. gaps, are skipped).

    ``dof_per_sample`` is a number, or one per sample (the tapped attacker's NIS sums
    over the rows it did not already know)."""
    ok = np.isfinite(nis)
    n = int(np.count_nonzero(ok))
    if n == 0:
        return Consistency("nis-chi2", None, None, None, None, None, 0)
    total = float(np.sum(nis[ok]))
    if isinstance(dof_per_sample, int):
        dof = n * dof_per_sample
    else:
        dof = round(float(np.sum(np.asarray(dof_per_sample)[ok])))
    if dof <= 0:
        return Consistency("nis-chi2", None, None, None, None, None, 0)
    # chi2(dof) cdf and survival function as regularised incomplete gamma functions
    cdf = float(scipy.special.gammainc(dof / 2.0, total / 2.0))
    sf = float(scipy.special.gammaincc(dof / 2.0, total / 2.0))
    p = min(1.0, 2.0 * min(cdf, sf))
    return Consistency("nis-chi2", p >= alpha, total, dof, p, total / n, n)


def controller_equation_consistency(
    controller: Controller, y: FloatArray, xc: FloatArray
) -> Consistency:
    """Relative residual of ``xc(k+1) = Ac xc(k) + Bc (y(k) - y0)`` on the logged samples."""
    y0 = controller.y_offset if controller.y_offset is not None else np.zeros(y.shape[1])
    pred = rows_times(xc[:-1], controller.A) + rows_times(y[:-1] - y0, controller.B)
    actual = xc[1:]
    ok = np.all(np.isfinite(pred), axis=1) & np.all(np.isfinite(actual), axis=1)
    n = int(np.count_nonzero(ok))
    if n == 0:
        return Consistency("controller-equation", None, None, None, None, None, 0)
    scale = float(np.linalg.norm(actual[ok]))
    res = float(np.linalg.norm(pred[ok] - actual[ok])) / scale if scale > 0 else 0.0
    return Consistency(
        "controller-equation", res <= CONTROLLER_RESIDUAL_TOL, res, None, None, None, n
    )


def actuator_error(
    controller: Controller, y: FloatArray, u: FloatArray, xc_hat: FloatArray
) -> FloatArray:
    """``u - (Cc xc^ + Dc (y - y0)) = Cc (xc - xc^)``: the estimate's error seen through ``u``.

    Rows are NaN where any input is missing. Needs the actuator map ``Cc, Dc``.
    """
    if controller.C is None or controller.D is None:
        raise ValueError("the actuator error needs the controller's C and D")
    y0 = controller.y_offset if controller.y_offset is not None else np.zeros(y.shape[1])
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged estimate overflows here
        return u - (rows_times(xc_hat, controller.C) + rows_times(y - y0, controller.D))
