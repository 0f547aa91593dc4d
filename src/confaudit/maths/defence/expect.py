"""What a log recorded with a defended model should show (Section 5.3), with error bars.

The paper's experiment: K_S defended at ``gamma_p = 0.1`` and ``10``, the attacker running
the time-invariant Kalman filter (the steady gain ``Lz`` of eq. 5). In steady state

* the attacker's error ``e = z - z^`` has covariance ``St`` (the recomputed ``Sigma~_inf``),
  so ``E ||xc - xc^||^2 = tr St_cc``: the audit's ``estimators.kalman.final_error_rms``
  estimates ``sqrt(tr St_cc)``;
* the states have covariance ``Sigma0`` before and ``Sigma0 + dS0`` after the defence:
  ``E ||x||^2`` barely moves, ``E ||xc||^2`` grows.

A sample mean over ``N`` consecutive samples of ``||Pe||^2`` for a stationary Gaussian
process ``e(k+1) = F e(k) + white noise`` with covariance ``S`` has variance
``(1/N) [c(0) + 2 sum_{d>=1} (1 - d/N) c(d)]`` with ``c(d) = 2 ||P F^d S P^T||_F^2``
(Isserlis: ``Cov(|a|^2, |b|^2) = 2 ||E[a b^T]||_F^2``); :func:`mean_square_sd` gives its
square root, so a comparison with a log can use a stated number of standard deviations.

How to hold an audited log against these numbers: ``audit``'s
``estimators.kalman.final_error_rms`` (last 10 % of ``N`` samples) should lie within a few
``final_error_rms_sd(N // 10)`` of ``final_error_rms``; the logged ``/plant/x`` and
``/controller/xc`` mean squares (after a burn-in, if the recorder starts away from the
stationary distribution) within a few ``state_sd`` of ``state_trace``; and the verdict
should equal ``verdict`` (never ``leaks``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from confaudit._validate import FloatArray, frozen
from confaudit.errors import DefenceError
from confaudit.maths import riccati
from confaudit.maths.closedloop import closed_loop
from confaudit.maths.defence.design import DefenceOptions, DefenceResult, design
from confaudit.model.records import Model

#: The two budgets of the paper's Section 5.3.
PAPER_GAMMAS = (0.1, 10.0)

Part = Literal["plant", "controller"]


def mean_square_sd(F: FloatArray, S: FloatArray, block: slice, samples: int) -> float:
    """Standard deviation of ``(1/N) sum_k ||e_block(k)||^2`` over ``N = samples``
    consecutive samples of the stationary process ``e(k+1) = F e(k) + w(k)``, ``Cov e = S``.
    """
    if samples < 1:
        raise ValueError("samples must be >= 1")
    G = np.array(S, dtype=float)  # E[e(k+d) e(k)^T] = F^d S
    c0 = 2.0 * float(np.sum(G[block, block] ** 2))
    total = c0
    for d in range(1, samples):
        G = F @ G
        c = 2.0 * float(np.sum(G[block, block] ** 2))
        total += 2.0 * (1.0 - d / samples) * c
        if c <= 1e-16 * c0:
            break
    return float(np.sqrt(max(total, 0.0) / samples))


@dataclass(frozen=True, eq=False)
class LogExpectations:
    """Theory-side numbers to hold an audited log of a defended model against.

    Attributes
    ----------
    gamma_p, verdict
        The budget and the defended verdict (``theory.analyse`` on the defended model).
    attacker_error_trace, attacker_error_trace_before
        ``tr St_cc`` with / without the defence: ``E ||xc - xc^||^2`` for the steady filter.
    final_error_rms, relative_final_error
        What the audit's ``estimators.kalman`` keys estimate: ``sqrt(tr St_cc)`` and
        ``sqrt(tr St_cc / tr Sigma0~_cc)``.
    plant_covariance_before/after, controller_covariance_before/after
        Blocks of ``Sigma0`` and ``Sigma0 + dS0`` (covariances of ``x`` and ``xc``).
    error_covariance
        ``St`` (whole state); ``error_dynamics = Az - Lz Cz`` with the steady gain ``Lz``;
        ``state_dynamics = Az'``.
    """

    gamma_p: float
    verdict: str
    n_x: int
    n_c: int
    attacker_error_trace: float
    attacker_error_trace_before: float
    final_error_rms: float
    relative_final_error: float
    plant_covariance_before: FloatArray
    plant_covariance_after: FloatArray
    controller_covariance_before: FloatArray
    controller_covariance_after: FloatArray
    error_covariance: FloatArray
    error_dynamics: FloatArray
    state_covariance: FloatArray
    state_dynamics: FloatArray

    def state_trace(self, part: Part, when: Literal["before", "after"] = "after") -> float:
        """``E ||x||^2`` (``plant``) or ``E ||xc||^2`` (``controller``)."""
        M = {
            ("plant", "before"): self.plant_covariance_before,
            ("plant", "after"): self.plant_covariance_after,
            ("controller", "before"): self.controller_covariance_before,
            ("controller", "after"): self.controller_covariance_after,
        }[(part, when)]
        return float(np.trace(M))

    def _blk(self, part: Part) -> slice:
        return slice(0, self.n_x) if part == "plant" else slice(self.n_x, self.n_x + self.n_c)

    def attacker_error_sd(self, samples: int) -> float:
        """SD of the mean of ``||xc - xc^||^2`` over ``samples`` consecutive samples."""
        return mean_square_sd(
            self.error_dynamics, self.error_covariance, self._blk("controller"), samples
        )

    def final_error_rms_sd(self, samples: int) -> float:
        """SD of ``sqrt(mean ||xc - xc^||^2)`` over ``samples`` samples (delta method): the
        error bar of the audit's ``final_error_rms`` (computed over the last 10 % of a log)."""
        return self.attacker_error_sd(samples) / (2.0 * max(self.final_error_rms, 1e-300))

    def state_sd(self, part: Part, samples: int) -> float:
        """SD of the mean of ``||x||^2`` or ``||xc||^2`` over ``samples`` consecutive samples
        of the defended loop."""
        return mean_square_sd(self.state_dynamics, self.state_covariance, self._blk(part), samples)

    def to_json(self, samples: int | None = None) -> dict[str, Any]:
        """The numbers (and, given a log length, their standard deviations)."""
        doc: dict[str, Any] = {
            "gamma_p": self.gamma_p,
            "verdict": self.verdict,
            "attacker_error_trace": self.attacker_error_trace,
            "attacker_error_trace_before": self.attacker_error_trace_before,
            "final_error_rms": self.final_error_rms,
            "relative_final_error": self.relative_final_error,
            "plant_state_trace": {
                "before": self.state_trace("plant", "before"),
                "after": self.state_trace("plant", "after"),
            },
            "controller_state_trace": {
                "before": self.state_trace("controller", "before"),
                "after": self.state_trace("controller", "after"),
            },
            "plant_covariance_after": self.plant_covariance_after.tolist(),
            "controller_covariance_after": self.controller_covariance_after.tolist(),
        }
        if samples is not None:
            doc["samples"] = samples
            doc["sd"] = {
                "attacker_error_trace": self.attacker_error_sd(samples),
                "final_error_rms": self.final_error_rms_sd(samples),
                "plant_state_trace": self.state_sd("plant", samples),
                "controller_state_trace": self.state_sd("controller", samples),
            }
        return doc


def log_expectations(result: DefenceResult) -> LogExpectations:
    """The numbers a log recorded with ``result.model`` should reproduce."""
    cl = closed_loop(result.model)
    St = np.asarray(result.Sigma_inf)
    Lz = riccati.predictor_gain(St, np.asarray(cl.Az), np.asarray(cl.Cz), np.asarray(cl.R))
    x, c = slice(0, result.n_x), slice(result.n_x, result.n_x + result.n_c)
    err = result.attacker_error("after", block=True)
    prior = float(np.trace(result.Sigma0_after[c, c]))
    return LogExpectations(
        gamma_p=result.options.gamma_p,
        verdict=str(result.verdict_after.verdict),
        n_x=result.n_x,
        n_c=result.n_c,
        attacker_error_trace=err,
        attacker_error_trace_before=result.attacker_error("before", block=True),
        final_error_rms=float(np.sqrt(max(err, 0.0))),
        relative_final_error=float(np.sqrt(max(err, 0.0) / prior)),
        plant_covariance_before=frozen(result.Sigma0_before[x, x]),
        plant_covariance_after=frozen(result.Sigma0_after[x, x]),
        controller_covariance_before=frozen(result.Sigma0_before[c, c]),
        controller_covariance_after=frozen(result.Sigma0_after[c, c]),
        error_covariance=frozen(St),
        error_dynamics=frozen(cl.Az - Lz @ cl.Cz),
        state_covariance=frozen(result.Sigma0_after),
        state_dynamics=frozen(cl.Az_prime),
    )


def expected_log_statistics(
    model: Model,
    gammas: Sequence[float] = PAPER_GAMMAS,
    options: DefenceOptions | None = None,
) -> tuple[LogExpectations, ...]:
    """Design the defence for each budget and return what its logs should show.

    With the bundled K_S model and the default budgets this is the theory side of the
    paper's Section 5.3 experiment (``record`` a log with each ``result.model``, ``audit``
    it, and compare the audit's ``estimators.kalman.final_error_rms`` and the logged
    states' mean squares with these numbers, to a few :meth:`LogExpectations.state_sd`).
    """
    if not gammas:
        raise DefenceError("gammas: give at least one budget")
    base = options or DefenceOptions(gamma_p=gammas[0])
    out = []
    for g in gammas:
        out.append(log_expectations(design(model, replace(base, gamma_p=g))))
    return tuple(out)
