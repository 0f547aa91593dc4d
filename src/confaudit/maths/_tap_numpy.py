"""Plain numpy twin of :mod:`confaudit.maths._tap_kernels` (the tapped attacker's
square-root array step), one sample per iteration with numpy's slicing.

The step's parts, in the order a step runs them (the covariance recursion
:func:`tap_recursion_numpy` and the replay
:func:`confaudit.maths.estimators._tap_replay_numpy.tap_step_numpy` both call them):
:func:`pre_array` assembles ``[H U, L_v; A U, L_xi; U, 0 (; I, 0)]``,
:func:`condition_rows` reflects the rows of ``m`` it accepts (residual variance above
``tol * max(Om_ii, scale_i)``) and eliminates the others by a fixed gain, :func:`triangularise` turns ``Zp`` into the next factor
(:func:`next_factor`), and :func:`window_step` carries a fixed-lag smoother's window one
step. The equations are in :mod:`confaudit.maths._tap_kernels`; the tests hold the numba
kernels to these.
"""

from __future__ import annotations

import numpy as np

from confaudit._validate import FloatArray
from confaudit.maths._tap_kernels import TapOutputs, TapRule, TapSystem


def reflect(M: FloatArray, i: int, c: int, first: int, rows: int) -> None:
    """Householder from the right on columns ``c:``: row ``i`` keeps only column ``c``;
    rows ``first:rows`` get the same reflection."""
    x = M[i, c:].copy()
    alpha = float(np.linalg.norm(x))
    if alpha == 0.0:
        return
    s = -alpha if x[0] >= 0.0 else alpha
    v = x
    v[0] -= s
    vv = float(v @ v)
    if vv > 0.0:
        block = M[first:rows, c:]
        block -= np.outer(block @ v, v) * (2.0 / vv)
    M[i, c] = s
    M[i, c + 1 :] = 0.0


def pre_array(sy: TapSystem, U: FloatArray, probe: bool) -> FloatArray:
    """Rows: ``[H U, L_v]``, ``[A U, L_xi]``, ``[U, 0]`` (filter), ``[I, 0]`` (probe)."""
    A, L_xi, H, L_v = sy.A, sy.L_xi, sy.H, sy.L_v
    n, q, r = A.shape[0], H.shape[0], L_xi.shape[1]
    rows = q + (3 if probe else 2) * n
    M = np.zeros((rows, n + r))
    M[:q, :n], M[:q, n:] = H @ U, L_v
    M[q : q + n, :n], M[q : q + n, n:] = A @ U, L_xi
    M[q + n : q + 2 * n, :n] = U
    if probe:
        M[q + 2 * n :, :n] = np.eye(n)
    return M


def condition_rows(
    M: FloatArray, q: int, sy: TapSystem, tol: float
) -> tuple[int, list[int], list[float], list[tuple[int, int]]]:
    """Triangularise the ``q`` rows of ``m``, conditioning on the rows above the tolerance
    and eliminating the others by their fixed gain ``sy.gain0[:, a]`` (see
    :func:`confaudit.maths._tap_kernels.condition_rows`): the columns used, the row of
    each and its pivot over its scale, and each eliminated row with the number of
    columns used before it."""
    n = sy.A.shape[0]
    rows, cols = M.shape
    free = min(rows, q + 2 * n)  # the probe rows are no function of the estimate
    c = 0
    accepted: list[int] = []
    ratios: list[float] = []
    fixed: list[tuple[int, int]] = []
    for a in range(q):
        if c >= cols:
            break
        resid = float(M[a, c:] @ M[a, c:])
        ref = max(float(M[a] @ M[a]), float(sy.scale[a]))
        if resid > tol * ref and resid > 0.0:
            reflect(M, a, c, a + 1, rows)
            accepted.append(a)
            ratios.append(resid / ref)
            c += 1
            continue
        g = sy.gain0[:, a]
        if resid == 0.0 or float(sy.H[a] @ g) == 0.0:
            continue
        coef = np.concatenate([sy.H @ g, sy.A @ g, g])[a + 1 : free]
        M[a + 1 : free, c:] -= np.outer(coef, M[a, c:])
        M[a, c:] = 0.0
        fixed.append((a, c))
    return c, accepted, ratios, fixed


def triangularise(M: FloatArray, q: int, n: int, c: int) -> None:
    """Triangularise ``Zp`` (rows ``q:q+n``, columns ``c:``), the rows below along."""
    rows, cols = M.shape
    for i in range(n):
        if c + i >= cols:
            break
        reflect(M, q + i, c + i, q + i + 1, rows)


def next_factor(M: FloatArray, q: int, n: int, c: int) -> FloatArray:
    """``U`` of the next step: ``Zp``'s first ``n`` columns from ``c``, zero past the last."""
    width = min(n, M.shape[1] - c)
    U = np.zeros((n, n))
    U[:, :width] = M[q : q + n, c : c + width]
    return U


def window_step(
    V: FloatArray, G: FloatArray, probe: FloatArray, c: int, close: bool
) -> tuple[FloatArray, FloatArray | None]:
    """Map the window rows ``V`` by the step (``W = V Th_top``); on ``close`` return
    ``Ps = G + W[:, c:] W[:, c:]^T``, else keep ``W[:, c:c+n]`` in ``V`` and add the Gram
    matrix of ``W[:, c+n:]`` to ``G`` (both in place). Returns ``W`` and ``Ps``."""
    n = V.shape[1]
    W = V @ probe
    if close:
        return W, G + W[:, c:] @ W[:, c:].T
    width = min(n, probe.shape[1] - c)
    V[...] = 0.0
    V[:, :width] = W[:, c : c + width]
    G += W[:, c + n :] @ W[:, c + n :].T
    return W, None


def tap_recursion_numpy(
    sy: TapSystem, rule: TapRule, U0: FloatArray, out: TapOutputs
) -> tuple[int, int, int]:
    """Reference twin of :func:`confaudit.maths._tap_kernels.tap_recursion` (same contract,
    same algorithm: see that module)."""
    c0, c1, steps, lag, smooth_steps, rtol, patience, tol, trace_rtol, floor, stop = rule
    n, q = sy.A.shape[0], sy.H.shape[0]
    nc = c1 - c0
    blk = slice(c0, c1)
    use_smooth = smooth_steps >= 0
    slots = lag + 1 if use_smooth else 1
    U = np.array(U0)
    V = np.zeros((slots, nc, n))
    G = np.zeros((slots, nc, nc))
    start = np.full(slots, -1)
    k_end = max(steps, smooth_steps + lag) if use_smooth else steps
    streak, conv, last, steady, smoothed, t = 0, -1, -1, -1, -1, 0
    opening = use_smooth
    Pprev = U @ U.T
    stored = out.pred_diag.shape[0] > 0
    while True:
        main = last < 0
        P = U @ U.T
        if main and t > 0:
            change = float(np.max(np.abs(P - Pprev)))
            tr, tr_prev = float(np.trace(P[blk, blk])), float(np.trace(Pprev[blk, blk]))
            quiet = change <= rtol * float(np.max(np.abs(P))) and abs(tr - tr_prev) <= (
                trace_rtol * max(abs(tr), floor)
            )
            streak = streak + 1 if quiet else 0
            if streak >= patience:
                conv = t
        is_last = main and (conv >= 0 or t >= k_end)
        if is_last:
            last = t
        if use_smooth and ((main and opening and t <= smooth_steps) or is_last):
            s = t % slots
            start[s], V[s], G[s] = t, U[blk], 0.0
            if is_last:
                steady = s
        M = pre_array(sy, U, use_smooth)
        c, _, _, _ = condition_rows(M, q, sy, tol)
        Zf = M[q + n : q + 2 * n, c:]
        Pf = Zf @ Zf.T
        if main and t <= steps:
            out.pred[t], out.filt[t] = np.trace(P[blk, blk]), np.trace(Pf[blk, blk])
            if stored:
                out.pred_diag[t], out.filt_diag[t] = np.diag(P)[blk], np.diag(Pf)[blk]
            if stop >= 0.0 and out.filt[t] <= stop:
                opening = False
        if is_last:
            out.final_pred[:], out.final_filt[:] = P, Pf
        triangularise(M, q, n, c)
        if use_smooth:
            probe = M[q + 2 * n :]
            for s in range(slots):
                if start[s] < 0:
                    continue
                _, Ps = window_step(V[s], G[s], probe, c, t - start[s] == lag)
                if Ps is None:
                    continue
                kk = int(start[s])
                if kk <= smooth_steps and kk == smoothed + 1:
                    out.smooth[kk] = np.trace(Ps)
                    if out.smooth_diag.shape[0]:
                        out.smooth_diag[kk] = np.diag(Ps)
                    smoothed = kk
                if s == steady:
                    out.final_smooth[:] = Ps
                    steady = -2
                start[s] = -1
        if last >= 0 and (not use_smooth or steady == -2):
            break
        U = next_factor(M, q, n, c)
        Pprev = P
        t += 1
    return conv, last, smoothed
