"""What a log shows, beside what the theory predicts.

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

Actuator replay: when ``u`` is logged, the controller's own replay of it from the heard
``y`` (the replica, ``u^ = Cc xc^ + Dc (y - y0)``) is part of the test. For a controller
with ``rho(Ac) < 1`` and the right model, ``xc - xc^ = Ac^k (xc(0) - xc^(0))`` vanishes, so
over the last samples ``||u - u^|| / ||u||`` is small and the fit of every channel that
varies, ``100 (1 - ||u_j - u^_j|| / ||u_j - mean u_j||)``, near 100 %; a model that does not
reproduce the logged ``u`` does not fit, whatever the other tests say. The bounds are
identify's poor free-run fit (:data:`confaudit.maths.simfit.POOR_FIT`, 50 %) and
``ACTUATOR_REPLAY_TOL = 1 - POOR_FIT / 100``, the same bound for a signal of zero mean (it
alone judges a constant ``u``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import scipy.special

from confaudit._validate import FloatArray
from confaudit.maths.blockstats import (
    ControllerResidual,
    ErrorSummary,
    MeanOf,
    TailSummary,
    actuator_rows,
)
from confaudit.maths.simfit import POOR_FIT
from confaudit.model.records import Controller

__all__ = [
    "ACTUATOR_REPLAY_TOL",
    "ALPHA",
    "CONTROLLER_RESIDUAL_TOL",
    "TAIL_FRACTION",
    "ActuatorReplay",
    "Consistency",
    "ErrorSummary",
    "actuator_error",
    "controller_consistency",
    "controller_equation_consistency",
    "error_summary",
    "nis_consistency",
    "nis_test",
    "rows_times",
    "tail_slice",
    "with_actuator_replay",
]

#: Fraction of the samples (the last ones) over which final errors are averaged.
TAIL_FRACTION = 0.1
#: Significance level of the consistency test.
ALPHA = 1e-3
#: Largest relative residual of the controller equation that counts as a match.
CONTROLLER_RESIDUAL_TOL = 1e-6
#: Largest relative error of the replayed ``u`` over the tail that counts as a match.
ACTUATOR_REPLAY_TOL = 1.0 - POOR_FIT / 100.0


@dataclass(frozen=True)
class ActuatorReplay:
    """The replica's replay of the logged ``u`` over the tail (see module docstring).

    ``relative_error`` is ``sqrt(sum ||u - u^||^2 / sum ||u||^2)`` over the tail rows
    (``inf`` once the replica diverged); ``passed`` is ``None`` when the test cannot judge
    (``rho(Ac) >= 1``: the replica's initial error need not vanish, or no row compared).
    """

    estimator: str
    relative_error: float | None
    threshold: float
    samples: int
    passed: bool | None
    controller_spectral_radius: float
    #: Per actuator channel, the normalised-RMSE fit in % over the same rows (NaN: no
    #: variation to fit; ``-inf``: diverged), as identify reports it.
    fit_percent: tuple[float, ...] | None = None

    def to_json(self) -> dict[str, object]:
        r = self.relative_error
        fit = self.fit_percent
        return {
            "estimator": self.estimator,
            "relative_error": r if r is not None and np.isfinite(r) else None,
            "diverged": r is not None and not np.isfinite(r),
            "threshold": self.threshold,
            "samples": self.samples,
            "passed": self.passed,
            "fit_percent": None if fit is None else [v if np.isfinite(v) else None for v in fit],
        }

    @staticmethod
    def judge(
        estimator: str,
        summary: ErrorSummary,
        controller_spectral_radius: float,
        *,
        diverged: bool = False,
        threshold: float = ACTUATOR_REPLAY_TOL,
        fit_percent: tuple[float, ...] | None = None,
    ) -> ActuatorReplay:
        """The test from the replica's tail summary of the actuator error.

        Judged only for ``rho(Ac) < 1``: then the right model's replica forgets its
        initial error, and one that diverged, misses ``u`` by more than ``threshold``
        or fits a channel of ``u`` that varies below ``POOR_FIT`` % (identify's poor fit)
        is the wrong model. With ``rho(Ac) >= 1`` the right model's
        replica keeps (or amplifies) its initial error, so the replay decides nothing.
        """
        rel = summary.relative_final_error
        if diverged or (
            summary.final_error_rms is not None and not np.isfinite(summary.final_error_rms)
        ):
            rel = float("inf")  # diverged: the replay reproduces nothing
        passed: bool | None = None
        if rel is not None and controller_spectral_radius < 1.0:
            fits = [v for v in fit_percent or () if not np.isnan(v)]
            passed = bool(rel <= threshold) and all(v >= POOR_FIT for v in fits)
        if fit_percent is not None and rel is not None and not np.isfinite(rel):
            fit_percent = tuple(-np.inf for _ in fit_percent)
        return ActuatorReplay(
            estimator,
            rel,
            threshold,
            summary.tail_samples,
            passed,
            controller_spectral_radius,
            fit_percent,
        )


@dataclass(frozen=True)
class Consistency:
    """Outcome of the model-versus-log test (see module docstring)."""

    method: Literal["nis-chi2", "controller-equation", "actuator-replay", "none"]
    passed: bool | None
    statistic: float | None
    dof: int | None
    p_value: float | None
    mean_nis: float | None
    samples: int
    #: The replay of the logged ``u``, when it was part of the test.
    actuator_replay: ActuatorReplay | None = None

    def to_json(self) -> dict[str, object]:
        return {
            "method": self.method,
            "statistic": self.statistic,
            "dof": self.dof,
            "p_value": self.p_value,
            "mean_nis": self.mean_nis,
            "samples": self.samples,
            "alpha": ALPHA if self.method == "nis-chi2" else None,
            "actuator_replay": None
            if self.actuator_replay is None
            else self.actuator_replay.to_json(),
        }

    @property
    def fails_on_actuator(self) -> bool:
        """The test failed because the model does not reproduce the logged ``u``."""
        return self.actuator_replay is not None and self.actuator_replay.passed is False


def with_actuator_replay(base: Consistency, replay: ActuatorReplay | None) -> Consistency:
    """``base`` with the actuator replay joined: it fails if either fails, passes if one
    passes and neither fails. Where ``base`` had no test (``none``, or no data), the
    method becomes ``actuator-replay`` and the statistic the replay's relative error."""
    if replay is None:
        return base
    parts = [p for p in (base.passed, replay.passed) if p is not None]
    passed = None if not parts else all(parts)
    if base.passed is None and replay.passed is not None:
        rel = replay.relative_error
        return Consistency(
            "actuator-replay",
            passed,
            rel if rel is not None and np.isfinite(rel) else None,
            None,
            None,
            None,
            replay.samples,
            replay,
        )
    return replace(base, passed=passed, actuator_replay=replay)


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
    """Summarise ``error = xc - xc^`` (rows NaN where unknown) against ``reference = xc``.

    Over the tail (:func:`tail_slice`), the rows with a known error (no NaN; an infinite
    error, a diverged estimate, counts as infinity) and a finite reference; the means are
    of exact sums (:mod:`confaudit._exactsum`), as the streaming audit takes them.
    """
    tail = tail_slice(error.shape[0], fraction)
    acc = TailSummary(tail.start)
    acc.add(np.ascontiguousarray(error, dtype=np.float64), np.ascontiguousarray(reference), 0)
    return acc.result()


def nis_test(total: float, n: int, dof: int, alpha: float = ALPHA) -> Consistency:
    """The two-sided chi-square test of a NIS sum ``total`` over ``n`` samples with ``dof``
    degrees of freedom in all (``n n_y`` for the paper's attacker)."""
    if n == 0 or dof <= 0:
        return Consistency("nis-chi2", None, None, None, None, None, 0)
    # chi2(dof) cdf and survival function as regularised incomplete gamma functions
    cdf = float(scipy.special.gammainc(dof / 2.0, total / 2.0))
    sf = float(scipy.special.gammaincc(dof / 2.0, total / 2.0))
    p = min(1.0, 2.0 * min(cdf, sf))
    return Consistency("nis-chi2", p >= alpha, total, dof, p, total / n, n)


def nis_consistency(
    nis: FloatArray, dof_per_sample: int | FloatArray, alpha: float = ALPHA
) -> Consistency:
    """Two-sided chi-square test of the summed NIS (NaN entries, i.e. gaps, are skipped;
    the sum is exact). ``dof_per_sample`` is a number, or one per sample (the tapped
    attacker's NIS sums over the rows it did not already know)."""
    acc = MeanOf()
    acc.add(nis)
    if isinstance(dof_per_sample, int):
        dof = acc.count * dof_per_sample
    else:
        ok = np.isfinite(nis)
        dof = round(float(np.sum(np.asarray(dof_per_sample)[ok])))
    return nis_test(acc.total, acc.count, dof, alpha)


def controller_consistency(result: tuple[float, int] | None) -> Consistency:
    """The controller-equation test from ``(relative residual, rows)`` (``None``: no row)."""
    if result is None:
        return Consistency("controller-equation", None, None, None, None, None, 0)
    res, n = result
    return Consistency(
        "controller-equation", res <= CONTROLLER_RESIDUAL_TOL, res, None, None, None, n
    )


def controller_equation_consistency(
    controller: Controller, y: FloatArray, xc: FloatArray
) -> Consistency:
    """Relative residual of ``xc(k+1) = Ac xc(k) + Bc (y(k) - y0)`` on the logged samples
    (Frobenius norms over the rows where both sides are finite, sums exact)."""
    y0 = controller.y_offset if controller.y_offset is not None else np.zeros(y.shape[1])
    acc = ControllerResidual(np.array(controller.A), np.array(controller.B), np.asarray(y0))
    acc.add(y, xc)
    return controller_consistency(acc.result())


def actuator_error(
    controller: Controller, y: FloatArray, u: FloatArray, xc_hat: FloatArray
) -> FloatArray:
    """``u - (Cc xc^ + Dc (y - y0)) = Cc (xc - xc^)``: the estimate's error seen through ``u``.

    Rows are NaN where any input is missing. Needs the actuator map ``Cc, Dc``.
    """
    if controller.C is None or controller.D is None:
        raise ValueError("the actuator error needs the controller's C and D")
    y0 = controller.y_offset if controller.y_offset is not None else np.zeros(y.shape[1])
    out = np.empty(np.shape(u))
    actuator_rows(
        np.array(controller.C),
        np.array(controller.D),
        np.asarray(y0, dtype=np.float64),
        np.ascontiguousarray(y, dtype=np.float64),
        np.ascontiguousarray(u, dtype=np.float64),
        np.ascontiguousarray(xc_hat, dtype=np.float64),
        out,
    )
    return out
