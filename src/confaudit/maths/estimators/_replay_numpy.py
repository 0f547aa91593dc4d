"""The plain numpy reference of the estimators (one sample per iteration).

The same recursions as the numba kernels of :mod:`confaudit.maths.estimators._replay_kernels`
(see :mod:`confaudit.maths.estimators.replay` for the equations), written with numpy's linear
algebra: the tests hold the kernels to these, and ``backend="numpy"`` runs them.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from confaudit._validate import FloatArray
from confaudit.maths.estimators._replay_kernels import (
    FINITE,
    FIRST_FROZEN,
    FROZEN,
    K0,
    STREAK,
    BoolArray,
    PredictorOutputs,
    PredictorRule,
    PredictorState,
    PredictorSystem,
)

# --- plain numpy reference (one sample per iteration, numpy linear algebra) -----------------


def replica_numpy(
    Ac: FloatArray,
    Bc: FloatArray,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    out: FloatArray,
    state: FloatArray,
) -> None:
    """Reference twin of :func:`confaudit.maths.estimators._replay_kernels.replica` (same contract)."""
    xh = np.array(state)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(y.shape[0]):
            out[k] = xh
            u = np.zeros_like(y_offset) if missing[k] else y[k] - y_offset
            xh = Ac @ xh + Bc @ u
    state[:] = xh


def _nis(r: FloatArray, Sy: FloatArray, singular_pivot: float) -> float:
    if not (np.isfinite(r).all() and np.isfinite(Sy).all()):
        return float("nan")
    try:
        Lc = np.linalg.cholesky(0.5 * (Sy + Sy.T))
    except np.linalg.LinAlgError:
        return float("nan")
    if np.any(np.diag(Lc) ** 2 <= singular_pivot * np.diag(Sy)):
        return float("nan")
    t = scipy.linalg.solve_triangular(Lc, r, lower=True)
    value = float(t @ t)
    return value if np.isfinite(value) else float("nan")


def predictor_numpy(
    system: PredictorSystem,
    rule: PredictorRule,
    state: PredictorState,
    y: FloatArray,
    y_offset: FloatArray,
    missing: BoolArray,
    out: PredictorOutputs,
) -> None:
    """Reference twin of :func:`confaudit.maths.estimators._replay_kernels.predictor` (same contract;
    of the state it uses ``S``, ``z``, ``K`` and the flags of the recursion)."""
    Az, SRinv, Cz, Q, R, Az_prime, Q_prime, fixed_gain, optimal = system
    c0, c1, rtol, patience, singular_pivot = rule
    out_z, out_r, out_Sy, out_nis, out_diag, out_const, out_cov = out
    flags = state.flags
    S = np.array(state.S)
    zh = np.array(state.z)
    L = np.array(state.K) if optimal else np.array(fixed_gain)
    frozen_, finite = bool(flags[FROZEN]), bool(flags[FINITE])
    streak, first, k0 = int(flags[STREAK]), int(flags[FIRST_FROZEN]), int(flags[K0])
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(y.shape[0]):
            out_z[k] = zh
            out_diag[k] = np.diag(S)[c0:c1]
            if out_const.shape[0]:
                out_const[k] = frozen_
            if out_cov.shape[0]:
                out_cov[k] = S
            Sy = Cz @ S @ Cz.T + R
            if out_Sy.shape[0]:
                out_Sy[k] = Sy
            if missing[k]:
                out_r[k] = np.nan
                out_nis[k] = np.nan
                zh = Az_prime @ zh
                if finite:
                    S = Az_prime @ S @ Az_prime.T + Q_prime
                    S = 0.5 * (S + S.T)
                frozen_, streak = False, 0
                continue
            yk = y[k] - y_offset
            r = yk - Cz @ zh
            out_r[k] = r
            out_nis[k] = _nis(r, Sy, singular_pivot)
            if optimal and finite:
                L = np.asarray(np.linalg.solve(Sy.T, (Az @ S @ Cz.T).T).T, dtype=np.float64)
            zh = Az @ zh + SRinv @ yk + L @ r
            if frozen_ or not finite:
                continue
            F = Az - L @ Cz
            new = F @ S @ F.T + Q + L @ R @ L.T
            new = 0.5 * (new + new.T)
            change = float(np.max(np.abs(new - S)))
            scale = float(np.max(np.abs(new)))
            S = new
            if not (np.isfinite(change) and np.isfinite(scale)):
                finite = False
                S = np.full_like(S, np.nan)
                if optimal:
                    L = np.full_like(L, np.nan)
                continue
            streak = streak + 1 if change <= rtol * scale else 0
            if streak >= patience:
                frozen_ = True
                if first < 0:
                    first = k0 + k + 1
    state.S[:] = S
    state.z[:] = zh
    state.K[:] = L
    flags[FROZEN], flags[FINITE], flags[STREAK] = frozen_, finite, streak
    flags[FIRST_FROZEN], flags[K0] = first, k0 + y.shape[0]
