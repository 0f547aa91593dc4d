"""A mismatched attacker that taps other channels or filters, with a model of its own.

The attacker of :mod:`confaudit.maths.access` (tapped sensor rows ``S``, actuator rows
``T``, estimate ``predictor`` or ``filter``) builds its estimator from its own model. Both
measurement models are those of the tapped attacker (:func:`confaudit.maths.access.tap_model`), and the
attacker's own covariance recursion is its engine (:func:`confaudit.maths.taprecursion.tap_recursion`,
square-root, no inverse of a singular ``Rm``). From the attacker's limiting covariance
``P^`` its limiting gains (correlated form, generalised inverse ``Om^-``)::

    K^  = (Az'^ P^ H^^T + Sm^) Om^-,   Kf^ = P^ H^^T Om^-,   Om = H^ P^ H^^T + Rm^

make its predictor ``z^(k+1) = (Az'^ - K^ H^) z^(k) + K^ m(k)``, and its filter estimate
``z^(k|k) = z^(k) + Kf^ (m(k) - H^ z^(k))``. The truth's measurement ``m = H z + L_v eps``
and noise ``xi = L_xi eps`` (``eps ~ N(0, I)``) enter the augmented system of
:mod:`confaudit.maths.mismatch` in place of the paper's ``y``; its Lyapunov solution ``Pi``
gives the true error. The estimate is ``xc^ = A_e w + B_e eps(k)`` in the error coordinates
``w``, with ``B_e = 0`` for the predictor and the current noise for the filter (independent
of ``w(k)``), so that ``Cov(xc - xc^) = M Pi M^T + B_e B_e^T`` with ``M = [0, 0, I] - (A_e -
[S, 0, -I])``.

Only the limit is computed (the verdict of a tapped attacker is its limit too; no leak
time). The fixed-lag smoother is not covered: its estimate depends on ``L`` future
innovations, a lagged augmented system this module does not build.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from confaudit._validate import FloatArray
from confaudit.errors import ModelError, TheoryError
from confaudit.maths import _mismatch_kernels as kern
from confaudit.maths import mismatch as mm
from confaudit.maths.access import Access, Estimate, TapModel, tap_model
from confaudit.maths.attackers import Attackers
from confaudit.maths.closedloop import closed_loop, spectral_radius
from confaudit.maths.mismatch_verdict import (
    ZERO_RTOL,
    AttackerJudgement,
    analyse_mismatch,
    unknown,
    with_attacker,
)
from confaudit.maths.stronger import judge_with_stronger
from confaudit.maths.taprecursion import PIVOT_TOL, tap_recursion
from confaudit.maths.theory import Convergence, TheoryOptions, TheoryResult, Verdict
from confaudit.model.records import Model


def ginverse(Om: FloatArray, scale: FloatArray) -> FloatArray:
    """A generalised inverse of the PSD ``Om``: in the units of the prior innovation
    variances ``scale`` (as the tapped recursion judges its pivots), eigenvalues below
    :data:`confaudit.maths.taprecursion.PIVOT_TOL` are a direction already known, dropped."""
    d = np.sqrt(np.clip(scale, 0.0, None))
    D = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    w, V = np.linalg.eigh(D[:, None] * (0.5 * (Om + Om.T)) * D[None, :])
    keep = w > PIVOT_TOL
    inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    return np.asarray(D[:, None] * inv * D[None, :], dtype=np.float64)


def limiting_gains(tm: TapModel, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(K, Kf)`` of the module docstring from the covariance ``P`` of ``tm``'s predictor."""
    H = tm.H
    Om = H @ P @ H.T + tm.R
    inv = ginverse(Om, tm.scale)
    K = (tm.Az_prime @ P @ H.T + tm.S) @ inv
    Kf = P @ H.T @ inv
    return K, Kf


def analyse_tapped_mismatch(
    truth: Model, attacker: Model, access: Access, options: TheoryOptions | None = None
) -> TheoryResult:
    """The verdict for ``attacker``'s tapped predictor or filter on ``truth`` (its limit).

    Raises
    ------
    ModelError
        Dimensions disagree, a model lacks the plant or ``C, D``, or the smoother is asked for.
    """
    opt = options or TheoryOptions()
    mm.check_dimensions(truth, attacker)
    if access.estimate is Estimate.SMOOTHER:
        raise ModelError(
            "the smoother of an attacker with its own model is not computed (its estimate "
            "depends on future innovations); judge the predictor or the filter",
            parameter="estimate",
        )
    base = Attackers(truth, opt).judge(access)
    belief = Attackers(attacker, opt).judge(access, cross=False)
    identified = attacker.controller.state_basis == "identified"
    measure: mm.ReadoutName = "free-response" if identified else "xc"
    if mm.same_matrices(truth, attacker):
        j = AttackerJudgement(
            attacker, True, "kalman", measure, belief,
            base.closed_loop_spectral_radius, None, base.attacker_error_trace is not None,
        )  # fmt: skip
        return with_attacker(base, j, exact=True)
    for m, who in ((truth, "true"), (attacker, "attacker's")):
        if m.plant is None or not m.controller.has_actuator_map:
            raise ModelError(
                f"a tapped attacker needs the {who} model's plant and actuator map (C, D)",
                parameter="attacker_model" if who != "true" else "model",
            )
    cl, acl = closed_loop(truth), closed_loop(attacker)
    if cl.Sigma0 is None:
        j = AttackerJudgement(attacker, False, "kalman", measure, belief, None, None, None)
        return with_attacker(base, j, exact=False)
    if acl.Sigma0 is None:
        j = AttackerJudgement(
            attacker, False, "kalman", measure, belief, acl.closed_loop_spectral_radius, None, None
        )
        return unknown(base, j)
    tm_t, tm_a = tap_model(truth, cl, access), tap_model(attacker, acl, access)
    seq = tap_recursion(tm_a, opt.horizon)
    value, prior, rho = stationary_error(truth, tm_t, attacker, tm_a, seq.final_predictor, measure)
    j = AttackerJudgement(
        attacker, False, "kalman", measure, belief, acl.closed_loop_spectral_radius, rho,
        value is not None,
    )  # fmt: skip
    return _verdict(base, j, value, prior, seq.converged_at, opt)


def stationary_error(
    truth: Model,
    tm_t: TapModel,
    attacker: Model,
    tm_a: TapModel,
    P: FloatArray,
    measure: mm.ReadoutName = "xc",
) -> tuple[float | None, float, float]:
    """``(error, prior, rho(Aw))``: the stationary true error of the attacker's estimator
    (``None`` when the augmented system has no stationary covariance)."""
    K, Kf = limiting_gains(tm_a, P)
    nx, nhx, nc = tm_t.n_x, tm_a.n_x, tm_t.n_c
    t = kern.Truth(
        np.array(tm_t.Az_prime), np.array(tm_t.L_xi), np.array(tm_t.L_v), np.array(tm_t.H),
        np.eye(tm_t.L_xi.shape[1]), int(nx),
    )  # fmt: skip
    F = np.ascontiguousarray(tm_a.Az_prime - K @ tm_a.H)
    A, E = kern.augmented(t, F, np.ascontiguousarray(K), nhx)
    rho = spectral_radius(A)
    nz = nx + nc
    n = nz + nhx + nc
    # z^ = Z w, and the estimate x^c = A_e w + B_e eps (filter: the current innovation)
    Z = np.zeros((nhx + nc, n))
    Z[:nhx, nz : nz + nhx] = np.eye(nhx)
    Z[nhx:, nx:nz] = np.eye(nc)
    Z[nhx:, nz + nhx :] = -np.eye(nc)
    Iz = np.hstack([np.eye(nz), np.zeros((nz, nhx + nc))])
    kf = Kf[nhx:] if tm_a.access.estimate is Estimate.FILTER else np.zeros((nc, Kf.shape[1]))
    X = kf @ (tm_t.H @ Iz - tm_a.H @ Z)
    A_e = Z[nhx:] + X
    B_e = kf @ tm_t.L_v
    M = np.zeros((nc, n))
    M[:, n - nc :] = np.eye(nc)
    M_err = M - X  # xc - x^c = (Z_c + M - A_e) w - B_e eps, without cancellation
    Sc = np.array(tm_t.Sigma0)[nx:, nx:]
    c, a = truth.controller, attacker.controller
    assert c.C is not None and a.C is not None
    if measure == "free-response":
        G, Gh = mm.observability(c.C, c.A), mm.observability(a.C, a.A)
        Sx = np.hstack([np.zeros((nc, nx)), np.eye(nc), np.zeros((nc, nhx + nc))])
        R_w = G @ Sx - Gh @ A_e
        R_n = -Gh @ B_e
        prior = float(np.trace(G @ Sc @ G.T))
    else:
        R_w, R_n = M_err, -B_e
        prior = float(np.trace(Sc))
    if not rho < 1.0 - mm.STABLE_MARGIN:
        return None, prior, rho
    try:
        Pi = mm.augmented_lyapunov(A, E @ E.T)
    except TheoryError:
        return None, prior, rho
    value = float(np.trace(R_w @ Pi @ R_w.T) + np.trace(R_n @ R_n.T))
    return max(value, 0.0), prior, rho


def _verdict(
    base: TheoryResult,
    j: AttackerJudgement,
    value: float | None,
    prior: float,
    converged_at: int | None,
    opt: TheoryOptions,
) -> TheoryResult:
    notes = [
        f"the attacker's estimator comes from its own model ({j.model_name or 'unnamed'}) "
        "on the tapped channels; the error is the true one, the limit of the augmented "
        "system [z; z^] at the attacker's limiting gain (no leak time is computed)"
    ]
    if converged_at is None:
        notes.append("the attacker's own recursion had not converged within the horizon")
    common: dict[str, Any] = {
        "prior_trace": prior,
        "leak_time": None,
        "converged_at": converged_at,
        "sequence": None,
        "basis": "numerical",
    }
    if value is None:
        notes.append(
            "the augmented system is unstable"
            + (f" (rho = {j.augmented_spectral_radius:.6g})" if j.augmented_spectral_radius else "")
            + ": the attacker's error grows without bound"
        )
        out = replace(
            base, verdict=Verdict.CONFIDENTIAL, perfectly_estimable=False,
            convergence=Convergence.NONE, attacker_error_trace=None, residual_ratio=None,
            attacker_error_trace_at_horizon=None, notes=tuple(notes), **common,
        )  # fmt: skip
        return with_attacker(out, j, exact=False)
    ratio = value / prior if prior > 0 else None
    zero = ratio is not None and ratio <= ZERO_RTOL
    if zero:
        verdict, conv = Verdict.LEAKS, Convergence.EXPONENTIAL
    else:
        small = ratio is not None and ratio < opt.min_residual
        verdict, conv = (Verdict.PARTIAL if small else Verdict.CONFIDENTIAL), Convergence.NONE
    out = replace(
        base, verdict=verdict, perfectly_estimable=zero, convergence=conv,
        attacker_error_trace=value, residual_ratio=ratio, attacker_error_trace_at_horizon=value,
        notes=tuple(notes), **common,
    )  # fmt: skip
    return with_attacker(out, j, exact=False)


def judge_attacker_model(
    truth: Model,
    attacker: Model,
    access: Access,
    options: TheoryOptions | None = None,
) -> TheoryResult:
    """The verdict for ``attacker``'s estimator of the kind ``access`` names on ``truth``.

    A bit-identical model is the attacker ``check`` judges without an attacker model: its
    verdict, with the stronger attackers, unchanged. Otherwise the paper's attacker is judged by
    :func:`confaudit.maths.mismatch_verdict.analyse_mismatch` (the time-varying recursion),
    any other by :func:`analyse_tapped_mismatch` (its limit).
    """
    opt = options or TheoryOptions()
    mm.check_dimensions(truth, attacker)
    if mm.same_matrices(truth, attacker):
        today, _ = judge_with_stronger(truth, access, opt)
        belief = Attackers(attacker, opt).judge(access, cross=False)
        measure: mm.ReadoutName = (
            "free-response" if attacker.controller.state_basis == "identified" else "xc"
        )
        est: mm.EstimatorName = (
            "kalman"
            if attacker.plant is not None and attacker.controller.has_actuator_map
            else "replica"
        )
        j = AttackerJudgement(
            attacker, True, est, measure, belief, today.closed_loop_spectral_radius, None,
            today.attacker_error_trace is not None,
        )  # fmt: skip
        return with_attacker(today, j, exact=True)
    if access.is_paper(truth.controller.n_y):
        return analyse_mismatch(truth, attacker, opt, base=Attackers(truth, opt).judge(access))
    return analyse_tapped_mismatch(truth, attacker, access, opt)
