"""The verdict (docs/json.md) for any attacker: tap set and estimate.

The paper's attacker (every sensor, no actuator, one-step predictor) is judged by
:func:`confaudit.maths.theory.analyse` unchanged: its theorems decide. Any other attacker
is judged numerically from the recursions of :mod:`confaudit.maths.taprecursion`:

* ``leaks`` when the recursion converges (relative change ``<= rtol``) within the
  horizon to ``tr Sc <= ZERO_RTOL * prior``: exponential convergence, numerically;
* ``leaks-slowly`` when it has not converged within the horizon but its limit is zero:
  proven when every sensor is tapped, ``rho(Ac) <= 1`` and ``Sigma_nu = 0`` (Theorem 1
  for the paper's predictor, and more data never increases a conditional covariance,
  so every stronger attacker's error is at most the predictor's), else when the value at
  the horizon is already ``<= ZERO_RTOL * prior``;
* ``partial`` / ``confidential`` by ``residual_ratio`` otherwise (the value at the
  horizon is an upper bound on the limit: the error never increases with ``k``).

When every sensor is tapped, ``rho(Ac) < 1`` and ``Sigma_nu = 0`` the leak is proven
exponential as well (the paper's bound, Proposition 2). Each numerical verdict carries a
second computation of its limit (:mod:`confaudit.maths.crosscheck`). The assumptions
gain ``attacker_knowledge`` (Assumption 4: every sensor, no actuator) and
``timely_estimate`` (Assumption 5: the predictor): when either is false, the paper's
theorems do not cover the attacker.

Without a plant model only the controller itself can be judged: with every sensor and
some actuator rows tapped, ``u - Dc y = Cc xc`` is a noise-free output of the known
system ``xc+ = Ac xc + Bc y``, so a deadbeat observer reconstructs every observable
mode of ``(T Cc, Ac)`` in at most ``n_c`` steps; the verdict is ``leaks`` when the
unobservable modes are stable (they are forgotten), else ``unknown``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from confaudit.maths.access import Access, Estimate, tap_model
from confaudit.maths.assumptions import RANK_RTOL
from confaudit.maths.closedloop import ClosedLoop
from confaudit.maths.crosscheck import cross_check
from confaudit.maths.riccati import RiccatiSequence
from confaudit.maths.taprecursion import TapSequence, tap_recursion
from confaudit.maths.theory import (
    Convergence,
    TheoryOptions,
    TheoryResult,
    Verdict,
    analyse,
    leak_time,
    residual_verdict,
)
from confaudit.model.records import Model

#: ``tr Sc <= ZERO_RTOL * prior_trace`` counts as zero (rounding of the recursion).
ZERO_RTOL = 1e-9
#: Horizon of the filter and smoother on every sensor and no actuator when rho(Ac) = 1:
#: their slow convergence is proven (they bound and are bounded through ``Ac`` by the
#: predictor's, Proposition 3), so the recursion is run only far enough for the leak time.
SLOW_HORIZON = 20_000
#: The smoother's ``Sc(k)`` is computed for ``k`` up to this many samples (beyond, it is
#: constant once the recursion has converged; each sample costs ``lag`` window updates).
SMOOTHER_STEPS = 10_000


def analyse_access(
    model: Model,
    access: Access,
    options: TheoryOptions | None = None,
    *,
    store_diag: bool = False,
    cross: bool = True,
) -> TheoryResult:
    """The verdict for ``access`` on ``model`` (see module docstring).

    ``cross=False`` skips the second method. Many attackers of one model are judged
    faster through :class:`Attackers`.

    Raises
    ------
    ModelError
        A tapped row does not exist, or actuator rows are tapped without an actuator map.
    """
    return Attackers(model, options or TheoryOptions()).judge(
        access, store_diag=store_diag, cross=cross
    )


@dataclass(frozen=True, eq=False)
class Attackers:
    """One model prepared once (closed loop, assumptions) for judging many attackers."""

    model: Model
    options: TheoryOptions = field(default_factory=TheoryOptions)
    #: The paper's attacker's analysis, when the caller has it already.
    paper_result: TheoryResult | None = None
    #: The model's closed loop, when the caller has it already.
    closed: ClosedLoop | None = None

    @cached_property
    def base(self) -> TheoryResult:
        """The model's analysis without the recursion (spectra, assumptions, closed loop)."""
        return analyse(self.model, replace(self.options, horizon=1), closed=self.closed)

    @cached_property
    def paper(self) -> TheoryResult:
        """The paper's attacker, by :func:`confaudit.maths.theory.analyse`."""
        if self.paper_result is not None:
            return self.paper_result
        return analyse(self.model, self.options, closed=self.loop)

    @property
    def loop(self) -> ClosedLoop | None:
        """The model's closed loop, computed once (``None`` without a plant or ``C``)."""
        return self.closed if self.closed is not None else self.base.closed

    def judge(
        self,
        access: Access,
        *,
        store_diag: bool = False,
        cross: bool = True,
        lean: bool = False,
    ) -> TheoryResult:
        """The verdict for ``access`` (see :func:`analyse_access`).

        ``lean``: the smoother's ``Sc(k)`` is computed only as far as its leak time needs
        (not at all when its limit stays above the threshold; else up to the filter's
        leak time, which bounds it), its sequence truncated there; exposure judges
        thousands of tap sets so.
        """
        model, opt = self.model, self.options
        access.check(model)
        n_y = model.controller.n_y
        flags = {
            "attacker_knowledge": access.all_sensors(n_y) and not access.actuators,
            "timely_estimate": access.estimate is Estimate.PREDICTOR,
        }
        if access.is_paper(n_y):
            r = analyse(model, opt, store_diag=True, closed=self.loop) if store_diag else self.paper
            return replace(
                r, access=access, basis="theorem", assumptions={**r.assumptions, **flags}
            )
        c = model.controller
        if model.plant is None or c.C is None or c.D is None:
            return _controller_only(model, access, opt, flags)
        base = self.base
        cl = base.closed
        assert cl is not None
        common: dict[str, Any] = {
            "access": access,
            "assumptions": {**base.assumptions, **flags},
            "basis": "numerical",
            "sequence": None,
        }
        if cl.Sigma0 is None:
            return replace(base, **common)
        tm = tap_model(model, cl, access)
        smoother = access.estimate is Estimate.SMOOTHER
        horizon = opt.horizon
        if _proven_slow(model, access, opt):
            horizon = min(horizon, SLOW_HORIZON)
        smooth_steps = min(horizon, SMOOTHER_STEPS) if smoother else None
        lag = access.lag if smoother else 0
        stop = None
        if smoother and lean:
            stop = opt.epsilon * tm.prior_trace
        seq = tap_recursion(
            tm,
            horizon,
            lag=lag,
            smooth_steps=smooth_steps,
            store_diag=store_diag,
            stop_smoothing_at=stop,
        )
        return _verdict(
            model, access, opt, base, tm.prior_trace, seq, common, tm if cross else None
        )


def _proven_slow(model: Model, access: Access, opt: TheoryOptions) -> bool:
    """Every sensor, no actuator, ``rho(Ac) = 1``, no defence: with ``y`` known,
    ``xc(k+1) = Ac xc(k) + Bc y(k)``, so the predictor's ``Sc(k+1+L)`` is
    ``Ac^(L+1) Ssc(k) Ac^(L+1)^T`` for the filter (``L = 0``) or smoother: all three fall
    equally slowly (Proposition 3)."""
    c = model.controller
    rho = float(np.max(np.abs(np.linalg.eigvals(c.A))))
    return (
        access.all_sensors(c.n_y)
        and not access.actuators
        and not c.defended
        and abs(rho - 1.0) <= opt.unit_circle_tol
    )


def _verdict(
    model: Model,
    access: Access,
    opt: TheoryOptions,
    base: TheoryResult,
    prior: float,
    seq: TapSequence,
    common: dict[str, Any],
    tm: Any,
) -> TheoryResult:
    est = access.estimate
    tol = opt.unit_circle_tol
    rho_c = base.controller_spectral_radius
    proven_zero = (
        access.all_sensors(model.controller.n_y)
        and not model.controller.defended
        and rho_c <= 1.0 + tol
    )
    proven_exponential = proven_zero and rho_c < 1.0 - tol
    trace = seq.trace(est)
    value = seq.limit(est)
    conv = seq.converged_at
    zero = ZERO_RTOL * prior
    notes: list[str] = [
        f"{access.label()}: the paper's theorems cover only the predictor on every sensor; "
        "this verdict is the limit of the recursion "
        f"(tr Sc <= {ZERO_RTOL:g} x prior counts as zero)"
    ]
    if conv is not None and value <= zero:
        verdict, convergence, err = Verdict.LEAKS, Convergence.EXPONENTIAL, max(value, 0.0)
    elif proven_exponential:
        # the paper's predictor leaks exponentially (Proposition 2) and bounds this error
        verdict, convergence, err = Verdict.LEAKS, Convergence.EXPONENTIAL, max(value, 0.0)
        if conv is None:
            notes.append("the recursion had not converged within the horizon")
    elif proven_zero or (conv is None and value <= zero):
        verdict, convergence = Verdict.LEAKS_SLOWLY, Convergence.SUB_EXPONENTIAL
        err = 0.0 if proven_zero else max(value, 0.0)
        notes.append(
            "the error tends to zero, slower than exponentially (the recursion had not "
            "converged within the horizon)"
            + ("; every sensor tapped and rho(Ac) = 1: Theorem 1's limit" if proven_zero else "")
        )
    else:
        err = max(value, 0.0)
        ratio = err / prior if prior > 0 else None
        convergence = Convergence.NONE
        verdict = residual_verdict(ratio, opt)
        if conv is None:
            notes.append(
                "the recursion had not converged within the horizon: attacker_error_trace "
                "is its value there, an upper bound on the limit"
            )
    check = None
    if tm is not None:
        check = cross_check(tm, est, access.lag, err, seq.final_predictor)
        if check.agrees is False:
            notes.append(
                f"cross-check disagrees: {check.method} gives {check.attacker_error_trace:.6g}"
            )
    riccati_like = RiccatiSequence(
        trace_c=trace,
        diag_c=seq.diag(est),
        final=seq.final(est),
        converged_at=conv,
        gain=np.zeros((seq.final_predictor.shape[0], 0)),
    )
    return replace(
        base,
        verdict=verdict,
        perfectly_estimable=verdict in (Verdict.LEAKS, Verdict.LEAKS_SLOWLY),
        convergence=convergence,
        attacker_error_trace=err,
        prior_trace=prior,
        residual_ratio=err / prior if prior > 0 else None,
        leak_time=leak_time(trace, prior, opt.epsilon),
        attacker_error_trace_at_horizon=float(trace[-1]),
        converged_at=conv,
        notes=tuple(notes),
        cross_check=check,
        options=opt,
        **{**common, "sequence": riccati_like},
    )


def _controller_only(
    model: Model, access: Access, opt: TheoryOptions, flags: dict[str, bool]
) -> TheoryResult:
    """No plant model: the replica, or a deadbeat observer on ``(T Cc, Ac)``."""
    c = model.controller
    r = analyse(model, opt)
    common: dict[str, Any] = {
        "access": access,
        "assumptions": {**r.assumptions, **flags},
        "basis": "numerical",
    }
    if not access.all_sensors(c.n_y):
        return replace(
            r,
            verdict=Verdict.UNKNOWN,
            convergence=Convergence.NONE,
            perfectly_estimable=False,
            attacker_error_trace=None,
            residual_ratio=None,
            leak_time=None,
            notes=(
                *r.notes,
                "an untapped sensor's signal drives the controller; without a plant model "
                "nothing describes it",
            ),
            **common,
        )
    if not access.actuators or c.C is None:
        return replace(r, **common)
    Ct = c.C[list(access.actuators)]
    rho_u = _unobservable_radius(c.A, Ct)
    if rho_u < 1.0 - opt.unit_circle_tol and not c.defended:
        return replace(
            r,
            verdict=Verdict.LEAKS,
            convergence=Convergence.EXPONENTIAL,
            perfectly_estimable=True,
            attacker_error_trace=0.0,
            residual_ratio=0.0 if r.prior_trace else None,
            notes=(
                f"{access.label()}: u - Dc y = Cc xc is noise free; a deadbeat observer "
                f"reconstructs xc (unobservable modes of (T Cc, Ac) have radius {rho_u:.6g})",
            ),
            **common,
        )
    return replace(
        r,
        verdict=Verdict.UNKNOWN,
        convergence=Convergence.NONE,
        notes=(*r.notes, "without a plant model the actuator taps cannot be judged further"),
        **common,
    )


def _unobservable_radius(A: np.ndarray, C: np.ndarray) -> float:
    """Largest ``|lam|`` of ``A`` unobservable from ``C`` (PBH test), 0 if none."""
    n = A.shape[0]
    scale = max(float(np.linalg.norm(A, 2)), float(np.linalg.norm(C, 2)), 1.0)
    worst = 0.0
    for lam in np.linalg.eigvals(A):
        Mx = np.vstack([lam * np.eye(n) - A, C.astype(complex)])
        sv = np.linalg.svd(Mx, compute_uv=False)
        if sv[n - 1] <= RANK_RTOL * scale:
            worst = max(worst, abs(lam))
    return float(worst)
